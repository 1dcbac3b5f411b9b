//! `cranio view` under 1,000 malformed requests (bad JSON, bad parameters, non-numbers, huge
//! bodies, unknown routes and methods, missing or wrong tokens, foreign Host and Origin headers,
//! garbage instead of HTTP): every one gets a 4xx with at most one line of reason, and the server
//! keeps serving Eq. 5 correctly afterwards.

mod view_support;

use cranio::rng::Rng;
use view_support::{f32_values, max_difference, raw, raw_request, request, serve_phantom, Server};

/// The malformed request number `i` (raw bytes) and what it is, for messages.
fn malformed(i: usize, rng: &mut Rng, server: &Server) -> (Vec<u8>, String) {
    let address = server.address;
    let token = format!("x-cranio-token: {}", server.token);
    let json = "Content-Type: application/json";
    let post = |headers: &[&str], body: &[u8]| raw(address, "POST", "/api/evaluate", headers, body);
    let bodies = [
        "",
        "{",
        "[]",
        "null",
        "{\"c_skull\": [NaN]}",
        "{\"c_fstt\": [Infinity]}",
        "{\"c_skull\": [1e400]}",
        "{\"c_skull\": [\"1\"]}",
        "{\"c_skull\": [[1]]}",
        "{\"c_skull\": 1}",
        "{\"c_skull\": [0, 0, 0]}",
        "{\"c_fstt\": [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]}",
        "{\"c_skull\": [11]}",
        "{\"c_fstt\": [-10.5]}",
        "{\"c_skull\": [], \"weight\": 2}",
        "{\"c_skull\": [1],}",
    ];
    let direction_bodies = [
        "{\"mode\": \"fstt\"}",
        "{\"index\": 0}",
        "{\"mode\": \"fstt\", \"index\": 99}",
        "{\"mode\": \"bone\", \"index\": 0}",
        "{\"mode\": \"skull\", \"index\": -1}",
        "{\"mode\": \"fstt\", \"index\": 0.5}",
        "{\"mode\": \"skull\", \"index\": 0, \"c_skull\": [NaN]}",
        "{\"mode\": \"fstt\", \"index\": 0, \"c_fstt\": [11]}",
        "{\"mode\": 1, \"index\": 0}",
    ];
    match i % 12 {
        0 | 1 => {
            let body = bodies[rng.below(bodies.len())];
            (
                post(&[&token, json], body.as_bytes()),
                format!("body {body:?}"),
            )
        }
        2 => {
            let pick = rng.below(bodies.len() + direction_bodies.len());
            let body = bodies
                .get(pick)
                .unwrap_or_else(|| &direction_bodies[pick - bodies.len()]);
            let request = raw(
                address,
                "POST",
                "/api/direction",
                &[&token, json],
                body.as_bytes(),
            );
            (request, format!("direction body {body:?}"))
        }
        3 => {
            let length = 1 + rng.below(200);
            let bytes: Vec<u8> = (0..length).map(|_| rng.next_u64() as u8).collect();
            (post(&[&token, json], &bytes), "random bytes".into())
        }
        4 => {
            // Over the body limit: a long but valid-looking array.
            let count = 20_000 + rng.below(200_000);
            let body = format!("{{\"c_skull\": [{}0]}}", "0,".repeat(count));
            (post(&[&token, json], body.as_bytes()), "huge body".into())
        }
        5 => {
            let paths = [
                "/api/nope",
                "/api",
                "/api/evaluate/x",
                "/../../etc/passwd",
                "/x",
            ];
            let path = paths[rng.below(paths.len())];
            let raw = format!(
                "GET {path}?token={} HTTP/1.1\r\nHost: {address}\r\nConnection: close\r\n\r\n",
                server.token
            );
            (raw.into_bytes(), format!("unknown route {path}"))
        }
        6 => {
            let raw = format!(
                "GET /api/evaluate HTTP/1.1\r\nHost: {address}\r\n{token}\r\nConnection: close\r\n\r\n"
            );
            (raw.into_bytes(), "wrong method".into())
        }
        7 => {
            let wrong = ["x-cranio-token: 0", "x-cranio-token: ", "X-Other: 1"];
            let header = wrong[rng.below(wrong.len())];
            (
                post(&[header, json], b"{}"),
                format!("token header {header:?}"),
            )
        }
        8 => {
            let origins = [
                "http://evil.example",
                "null",
                "https://127.0.0.1",
                "http://localhost:1",
            ];
            let origin = format!("Origin: {}", origins[rng.below(origins.len())]);
            (post(&[&token, json, &origin], b"{}"), origin)
        }
        9 => {
            let hosts = ["evil.example", "127.0.0.1:1", "", "localhost"];
            let host = hosts[rng.below(hosts.len())];
            let raw = format!(
                "GET /api/model HTTP/1.1\r\nHost: {host}\r\n{token}\r\nConnection: close\r\n\r\n"
            );
            (raw.into_bytes(), format!("Host {host:?}"))
        }
        10 => {
            let raw = format!(
                "GET /api/model?token={}x HTTP/1.1\r\nHost: {address}\r\nConnection: close\r\n\r\n",
                server.token
            );
            (raw.into_bytes(), "wrong query token".into())
        }
        _ => {
            let garbage = ["BLAH\r\n\r\n", "GET\r\n\r\n", "GET / HTTP/9.9\r\n\r\n"];
            let raw = garbage[rng.below(garbage.len())];
            (raw.as_bytes().to_vec(), format!("garbage {raw:?}"))
        }
    }
}

#[test]
fn a_thousand_malformed_requests_get_4xx_and_the_server_keeps_serving() {
    let (_dir, model, mut server) = serve_phantom();
    let mut rng = Rng::new(31);
    for i in 0..1000 {
        let (raw, what) = malformed(i, &mut rng, &server);
        let response = raw_request(server.address, &raw)
            .unwrap_or_else(|| panic!("request {i} ({what}): no response"));
        assert!(
            (400..500).contains(&response.status),
            "request {i} ({what}): status {} {}",
            response.status,
            response.text()
        );
        assert!(
            response.text().trim_end().lines().count() <= 1,
            "request {i} ({what}): {}",
            response.text()
        );
    }
    assert!(server.is_running(), "the server died");
    let body = br#"{"c_skull": [0.5], "c_fstt": [-1]}"#;
    let token = format!("x-cranio-token: {}", server.token);
    let response = request(server.address, "POST", "/api/evaluate", &[&token], body).unwrap();
    assert_eq!(response.status, 200, "{}", response.text());
    let ml = &model.multilinear;
    let reference = ml.evaluate(
        &ml.weights_skull(&[0.5]).unwrap(),
        &ml.weights_fstt(&[-1.0]).unwrap(),
    );
    let error = max_difference(&f32_values(&response.body), &reference);
    assert!(error < 1e-3, "Eq. 5 off by {error} mm after the attack");

    // The derivative along c_fstt[0]: positions X at c_fstt = [-1], then D; X + 2·D is Eq. 5 at
    // c_fstt = [1].
    let body = br#"{"c_skull": [0.5], "c_fstt": [-1], "mode": "fstt", "index": 0}"#;
    let response = request(server.address, "POST", "/api/direction", &[&token], body).unwrap();
    assert_eq!(response.status, 200, "{}", response.text());
    let values = f32_values(&response.body);
    assert_eq!(values.len(), 2 * reference.len());
    let (at, derivative) = values.split_at(reference.len());
    let error = max_difference(at, &reference);
    assert!(error < 1e-3, "the direction's positions off by {error} mm");
    let moved: Vec<f32> = at
        .iter()
        .zip(derivative)
        .map(|(x, d)| x + 2.0 * d)
        .collect();
    let reference = ml.evaluate(
        &ml.weights_skull(&[0.5]).unwrap(),
        &ml.weights_fstt(&[1.0]).unwrap(),
    );
    let error = max_difference(&moved, &reference);
    assert!(error < 1e-3, "X + 2·D off Eq. 5 by {error} mm");
}
