//! `cranio view`'s API as the page uses it, on a small phantom model: Eq. 5 at σ coordinates as
//! binary f32, the cached contraction for slider moves, and the guard (token, Host, Origin).

mod view_support;

use view_support::{
    f32_values, max_difference, phantom_model, request, serve_phantom,
    serve_phantom_reconstruction, RECONSTRUCTION_RMS,
};

/// Max |a − b| over `range`.
fn max_difference_in(a: &[f32], b: &[f32], range: std::ops::Range<usize>) -> f32 {
    max_difference(&a[range.clone()], &b[range])
}

#[test]
fn evaluate_returns_eq5_and_slider_moves_use_the_cache() {
    let (_dir, model, server) = serve_phantom();
    let token = format!("x-cranio-token: {}", server.token);
    let evaluate = |c_skull: &[f64], c_fstt: &[f64]| {
        let body = serde_json::json!({"c_skull": c_skull, "c_fstt": c_fstt}).to_string();
        let response = request(
            server.address,
            "POST",
            "/api/evaluate",
            &[&token, "Content-Type: application/json"],
            body.as_bytes(),
        )
        .expect("a response");
        assert_eq!(response.status, 200, "{}", response.text());
        assert_eq!(
            response.header("content-type"),
            Some("application/octet-stream")
        );
        let path = response.header("x-eval-path").unwrap_or("").to_owned();
        (f32_values(&response.body), path)
    };
    let info = request(server.address, "GET", "/api/model", &[&token], b"").unwrap();
    assert_eq!(info.status, 200);
    let info: serde_json::Value = serde_json::from_slice(&info.body).unwrap();
    let ml = &model.multilinear;
    assert_eq!(info["n_skin"], ml.n_skin);
    assert_eq!(info["skull_coordinates"], 2);
    assert_eq!(info["fstt_coordinates"], 2);

    let skin = 0..3 * ml.n_skin;
    let skull = 3 * ml.n_skin..ml.d_vert();
    let steps: [([f64; 2], [f64; 2], &str); 5] = [
        ([0.0, 0.0], [0.0, 0.0], "full"),
        ([0.0, 0.0], [1.0, 0.0], "new-skull-cache"),
        ([0.0, 0.0], [1.0, -1.5], "skull-cache"),
        ([1.2, 0.0], [1.0, -1.5], "new-fstt-cache"),
        ([1.2, -0.7], [1.0, -1.5], "fstt-cache"),
    ];
    let mut previous: Option<Vec<f32>> = None;
    for (i, (c_skull, c_fstt, expected_path)) in steps.into_iter().enumerate() {
        let (x, path) = evaluate(&c_skull, &c_fstt);
        assert_eq!(path, expected_path, "step {i}");
        let reference = ml.evaluate(
            &ml.weights_skull(&c_skull).unwrap(),
            &ml.weights_fstt(&c_fstt).unwrap(),
        );
        assert_eq!(x.len(), reference.len());
        assert!(max_difference(&x, &reference) < 1e-3, "step {i}");
        if let Some(before) = previous {
            let (skin_moved, skull_moved) = (
                max_difference_in(&x, &before, skin.clone()),
                max_difference_in(&x, &before, skull.clone()),
            );
            assert!(skin_moved > 0.1, "step {i}: skin moved {skin_moved} mm");
            if i <= 2 {
                // An FSTT move leaves the skull where it is.
                assert!(
                    skull_moved <= 1e-4,
                    "step {i}: skull moved {skull_moved} mm"
                );
            } else {
                assert!(skull_moved > 0.1, "step {i}: skull moved {skull_moved} mm");
            }
        }
        previous = Some(x);
    }
}

#[test]
fn the_guard_refuses_missing_tokens_foreign_hosts_and_origins() {
    let (_dir, _model, server) = serve_phantom();
    assert!(server.address.ip().is_loopback(), "{}", server.address);
    let token = format!("x-cranio-token: {}", server.token);
    let get = |path: &str, headers: &[&str]| {
        request(server.address, "GET", path, headers, b"").expect("a response")
    };
    assert_eq!(get("/api/model", &[&token]).status, 200);
    let query = format!("/api/model?token={}", server.token);
    assert_eq!(get(&query, &[]).status, 200);
    assert_eq!(get("/api/model", &[]).status, 401);
    assert_eq!(get("/api/model", &["x-cranio-token: 0000"]).status, 401);
    let foreign_origin = get("/api/model", &[&token, "Origin: http://evil.example"]);
    assert_eq!(foreign_origin.status, 403);
    assert_eq!(foreign_origin.text().lines().count(), 1);
    let own_origin = format!("Origin: http://{}", server.address);
    assert_eq!(get("/api/model", &[&token, &own_origin]).status, 200);
    // A request under a foreign name (DNS rebinding) is refused, page included.
    let raw = format!(
        "GET / HTTP/1.1\r\nHost: evil.example:{}\r\nConnection: close\r\n\r\n",
        server.address.port()
    );
    let rebound = view_support::raw_request(server.address, raw.as_bytes()).unwrap();
    assert_eq!(rebound.status, 403);
    // The page itself needs no token, is HTML and forbids foreign scripts.
    let page = get("/", &[]);
    assert_eq!(page.status, 200);
    assert!(page.text().contains("<canvas"));
    assert!(page
        .header("content-security-policy")
        .is_some_and(|csp| csp.contains("script-src 'self'")));
    assert_eq!(get("/viewer.js", &[]).status, 200);
}

#[test]
fn the_current_meshes_download_as_ply() {
    let (_dir, model, server) = serve_phantom();
    let ml = &model.multilinear;
    let path = format!(
        "/api/mesh.ply?part=skull&c_skull=1,-0.5&c_fstt=2&token={}",
        server.token
    );
    let response = request(server.address, "GET", &path, &[], b"").unwrap();
    assert_eq!(response.status, 200, "{}", response.text());
    assert!(response
        .header("content-disposition")
        .is_some_and(|d| d.contains("skull.ply")));
    let skull = cranio::io::ply::parse(&response.body, "skull.ply").unwrap();
    assert_eq!(skull.faces, model.skull_faces);
    let x = ml.evaluate(
        &ml.weights_skull(&[1.0, -0.5]).unwrap(),
        &ml.weights_fstt(&[2.0]).unwrap(),
    );
    let expected: Vec<f32> = x[3 * ml.n_skin..].to_vec();
    let written: Vec<f32> = skull
        .positions
        .iter()
        .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    assert!(max_difference(&written, &expected) < 1e-3);
    for bad in [
        "part=teeth",
        "part=skin&c_skull=x",
        "part=skin&c_fstt=1,2,3",
        "c_skull=1",
    ] {
        let path = format!("/api/mesh.ply?{bad}&token={}", server.token);
        let response = request(server.address, "GET", &path, &[], b"").unwrap();
        assert!(
            (400..500).contains(&response.status),
            "{bad}: {}",
            response.status
        );
        assert_eq!(response.text().trim_end().lines().count(), 1, "{bad}");
    }
}

#[test]
fn a_reconstruction_folder_is_served_mesh_by_mesh() {
    let (_dir, model, folder, server) = serve_phantom_reconstruction();
    let token = format!("x-cranio-token: {}", server.token);
    let get = |path: &str| request(server.address, "GET", path, &[&token], b"").unwrap();
    let info = get("/api/reconstruction");
    assert_eq!(info.status, 200, "{}", info.text());
    let info: serde_json::Value = serde_json::from_slice(&info.body).unwrap();
    assert_eq!(info["rms_mm"], RECONSTRUCTION_RMS);
    assert_eq!(info["report"]["p95_mm"], 2.5);
    let roles: Vec<&str> = info["meshes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["role"].as_str().unwrap())
        .collect();
    assert_eq!(roles, ["scan", "skull", "skin", "variant", "variant"]);
    assert_eq!(info["meshes"][4]["value"], 2.0);
    let skull = cranio::io::read_mesh(&folder.join("skull.ply")).unwrap();
    let response = get("/api/reconstruction/mesh?index=1");
    assert_eq!(response.status, 200);
    let n = skull.positions.len();
    let values = f32_values(&response.body[..12 * n]);
    let expected: Vec<f32> = skull
        .positions
        .iter()
        .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    assert_eq!(values, expected);
    let face_bytes = 12 * skull.faces.len();
    let faces: Vec<u32> = response.body[12 * n..12 * n + face_bytes]
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(faces, skull.faces.concat());
    // Then the skull's distances to the scan (the skull moved by 1 mm: all within 1 mm) and
    // its σ.
    assert_eq!(info["meshes"][1]["has_distance"], true);
    assert_eq!(info["meshes"][1]["has_sigma"], true);
    assert_eq!(info["meshes"][2]["has_distance"], false);
    let values = f32_values(&response.body[12 * n + face_bytes..]);
    assert_eq!(values.len(), 2 * n);
    let (distance, sigma) = values.split_at(n);
    assert!(distance.iter().all(|d| (0.0..=1.0 + 1e-4).contains(d)));
    assert!(distance.iter().any(|&d| d > 0.9));
    let expected = view_support::reconstruction_sigma(n);
    assert!(sigma
        .iter()
        .zip(&expected)
        .all(|(&a, &b)| (f64::from(a) - b).abs() < 1e-6));
    let ply = get("/api/reconstruction/mesh.ply?index=3");
    assert_eq!(ply.status, 200);
    let variant = cranio::io::ply::parse(&ply.body, "variant.ply").unwrap();
    assert_eq!(variant.faces, model.skin_faces);
    for (path, status) in [
        ("/api/reconstruction/mesh?index=5", 404),
        ("/api/reconstruction/mesh?index=x", 400),
        ("/api/reconstruction/mesh", 400),
    ] {
        let response = get(path);
        assert_eq!(response.status, status, "{path}: {}", response.text());
        assert_eq!(response.text().trim_end().lines().count(), 1, "{path}");
    }
}

#[test]
fn a_bad_reconstruction_folder_is_a_one_line_error() {
    let dir = tempfile::tempdir().unwrap();
    let model_path = dir.path().join("phantom.cranio");
    phantom_model().save(&model_path).unwrap();
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_cranio"))
        .args(["view", "--port", "0", "--model"])
        .arg(&model_path)
        .arg("--reconstruction")
        .arg(&empty)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with("error: ") && stderr.contains("params.json"),
        "{stderr}"
    );
}

#[test]
fn uploads_are_checked_and_fitted_one_at_a_time() {
    let (dir, model, server) = serve_phantom();
    let scan = std::fs::read(view_support::write_face_scan(dir.path(), &model)).unwrap();
    let token = format!("x-cranio-token: {}", server.token);
    let post = |query: &str, body: &[u8]| {
        let path = format!("/api/fit?{query}");
        request(server.address, "POST", &path, &[&token], body).expect("a response")
    };
    for (query, body, status) in [
        ("kind=face&name=scan.ply", &b"ply\nnonsense"[..], 422),
        ("kind=face&name=scan.xyz", &scan[..], 422),
        ("kind=teeth&name=scan.ply", &scan[..], 400),
        ("kind=face", &scan[..], 400),
    ] {
        let response = post(query, body);
        assert_eq!(response.status, status, "{query}: {}", response.text());
        assert_eq!(response.text().trim_end().lines().count(), 1, "{query}");
    }
    // Two fits at once: one is streamed to its end, the other refused with 429.
    let (first, second) = std::thread::scope(|scope| {
        let first = scope.spawn(|| post("kind=face&name=a.ply", &scan));
        let second = scope.spawn(|| {
            std::thread::sleep(std::time::Duration::from_millis(200));
            post("kind=face&name=b.ply", &scan)
        });
        (first.join().unwrap(), second.join().unwrap())
    });
    let mut statuses = [first.status, second.status];
    statuses.sort_unstable();
    assert_eq!(statuses, [200, 429], "{} / {}", first.text(), second.text());
    let streamed = if first.status == 200 { first } else { second };
    let text = streamed.text();
    assert!(
        text.contains("\"state\"") && text.contains("\"done\""),
        "{text}"
    );
    // The fit became the reconstruction.
    let info = request(server.address, "GET", "/api/reconstruction", &[&token], b"").unwrap();
    assert_eq!(info.status, 200, "{}", info.text());
    let info: serde_json::Value = serde_json::from_slice(&info.body).unwrap();
    assert!(
        info["rms_mm"].as_f64().is_some_and(|rms| rms < 1.0),
        "{info}"
    );
}

#[test]
fn uploads_over_the_limit_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("phantom.cranio");
    phantom_model().save(&path).unwrap();
    let server = view_support::Server::start_with(
        &path,
        &[
            std::ffi::OsStr::new("--max-upload"),
            std::ffi::OsStr::new("1"),
        ],
    );
    let token = format!("x-cranio-token: {}", server.token);
    let body = vec![b'x'; (1 << 20) + 1];
    let response = request(
        server.address,
        "POST",
        "/api/fit?kind=face&name=big.ply",
        &[&token],
        &body,
    )
    .unwrap();
    assert_eq!(response.status, 413, "{}", response.text());
}

/// Waits up to `seconds` for the server's thread count to fall to `at_most`; the last count.
fn threads_within(server: &view_support::Server, at_most: usize, seconds: u64) -> usize {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(seconds);
    loop {
        let threads = server.threads().unwrap_or(0);
        if threads <= at_most || std::time::Instant::now() > deadline {
            return threads;
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
}

#[test]
fn an_abandoned_fit_frees_the_server_and_leaves_nothing() {
    use std::io::{Read, Write};
    let dir = tempfile::tempdir().unwrap();
    // The server's own temp folder, to see that nothing is left in it; two rayon threads.
    let (server, model, temp) = view_support::Server::start_isolated(dir.path());
    // At start: the main thread and tokio's workers; a fit adds its blocking thread (which
    // tokio ends after 10 s idle) and the rayon pool (kept, two threads).
    let idle_threads = server.threads();
    let scan = std::fs::read(view_support::write_face_scan(dir.path(), &model)).unwrap();
    let token = format!("x-cranio-token: {}", server.token);
    let raw = view_support::raw(
        server.address,
        "POST",
        "/api/fit?kind=face&name=a.ply",
        &[&token],
        &scan,
    );
    {
        let mut stream = std::net::TcpStream::connect(server.address).unwrap();
        stream.write_all(&raw).unwrap();
        let mut seen = Vec::new();
        let mut buffer = [0u8; 4096];
        while !String::from_utf8_lossy(&seen).contains("\"state\"") {
            let n = stream.read(&mut buffer).unwrap();
            assert!(
                n > 0,
                "the fit's first state: {}",
                String::from_utf8_lossy(&seen)
            );
            seen.extend_from_slice(&buffer[..n]);
        }
        // The client goes away mid-fit.
    }
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let next = loop {
        let response = request(
            server.address,
            "POST",
            "/api/fit?kind=face&name=b.ply",
            &[&token],
            &scan,
        )
        .unwrap();
        if response.status != 429 {
            break response;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the abandoned fit holds the server"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    assert_eq!(next.status, 200, "{}", next.text());
    assert!(next.text().contains("\"done\""), "{}", next.text());
    let info = request(server.address, "GET", "/api/reconstruction", &[&token], b"").unwrap();
    let info: serde_json::Value = serde_json::from_slice(&info.body).unwrap();
    assert_eq!(
        info["meshes"][0]["name"], "b.ply",
        "only the finished fit is shown"
    );
    if let Some(idle) = idle_threads {
        let threads = threads_within(&server, idle + 2, 40);
        assert!(
            threads <= idle + 2,
            "{threads} threads left, {idle} at start (+ 2 rayon)"
        );
    }
    let left: Vec<_> = std::fs::read_dir(&temp).unwrap().collect();
    assert!(left.is_empty(), "temp files left: {left:?}");
}
