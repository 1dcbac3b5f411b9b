//! `cranio view` in headless Chromium (SwiftShader WebGL2) on a small phantom model: the page
//! loads without a console error, the canvas shows the meshes, an FSTT slider moves the skin and
//! not the skull, a skull slider moves both, and the page's positions are Eq. 5 at its sliders.
//! Screenshots are saved under the target's temp folder (`view-browser/`). Skips, saying why,
//! when Chromium or chromedriver is absent.

mod view_support;

use cranio_testkit::skip;
use std::path::Path;
use view_support::webdriver::{browser_paths, Browser};
use view_support::{
    reconstruction_sigma, request, serve_phantom, serve_phantom_reconstruction, write_face_scan,
    RECONSTRUCTION_RMS,
};

/// The page's clear colour as 8-bit RGB.
const BACKGROUND: [f64; 3] = [0.15 * 255.0, 0.16 * 255.0, 0.18 * 255.0];

/// Fraction of pixels of an RGB(A) PNG that differ from the background by more than 24 levels
/// in some channel, and the number of distinct colours among them.
fn drawn_fraction(png_bytes: &[u8]) -> (f64, usize) {
    let decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
    let mut reader = decoder.read_info().expect("a PNG");
    let mut buffer = vec![0; reader.output_buffer_size().expect("a PNG size")];
    let info = reader.next_frame(&mut buffer).expect("a PNG frame");
    let channels = info.color_type.samples();
    assert!(channels >= 3, "an RGB screenshot");
    let pixels: Vec<&[u8]> = buffer[..info.buffer_size()]
        .chunks_exact(channels)
        .collect();
    let drawn: Vec<[u8; 3]> = pixels
        .iter()
        .filter(|p| (0..3).any(|k| (f64::from(p[k]) - BACKGROUND[k]).abs() > 24.0))
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    let mut colours = drawn.clone();
    colours.sort_unstable();
    colours.dedup();
    (drawn.len() as f64 / pixels.len() as f64, colours.len())
}

fn positions(browser: &Browser) -> Vec<f64> {
    let value = browser.execute("return window.cranioViewer.positions();");
    value
        .as_array()
        .expect("positions")
        .iter()
        .map(|v| v.as_f64().expect("a number"))
        .collect()
}

/// Moves the range slider of `row` (`fstt-0`, `skull-1`, …) to `value` as a user would (an
/// `input` event) and waits for the frame that shows the result.
fn move_slider(browser: &Browser, row: &str, value: f64) {
    let script = format!(
        "const range = document.querySelector('#{row} input[type=range]');
         range.value = '{value}';
         range.dispatchEvent(new Event('input', {{bubbles: true}}));
         window.cranioViewer.idle().then(() => done(true));"
    );
    assert_eq!(browser.execute_async(&script), serde_json::json!(true));
}

fn max_difference(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn save(folder: &Path, name: &str, png: &[u8]) {
    let path = folder.join(name);
    std::fs::write(&path, png).expect("the screenshot is written");
    eprintln!("screenshot: {}", path.display());
}

/// The folder for the screenshots.
fn artefacts() -> std::path::PathBuf {
    let folder = Path::new(env!("CARGO_TARGET_TMPDIR")).join("view-browser");
    std::fs::create_dir_all(&folder).unwrap();
    folder
}

/// A headless browser showing `url` once the page is ready, or `None` after a skip line when
/// Chromium or chromedriver is absent.
fn open(url: &str) -> Option<Browser> {
    let (chromium, chromedriver) = match browser_paths() {
        Ok(paths) => paths,
        Err(reason) => {
            skip(reason);
            return None;
        }
    };
    let browser = Browser::start(&chromium, &chromedriver);
    browser.navigate(url);
    let ready = browser.execute_async(
        "window.cranioViewer.ready.then(() => done('ready'), (e) => done(String(e)));",
    );
    assert_eq!(ready, serde_json::json!("ready"));
    Some(browser)
}

/// Asserts that neither the page nor the console reported an error or a warning.
fn assert_no_errors(browser: &Browser) {
    let page_errors = browser.execute("return window.cranioViewer.errors;");
    assert_eq!(
        page_errors,
        serde_json::json!([]),
        "errors shown on the page"
    );
    let console: Vec<_> = browser
        .console_log()
        .into_iter()
        .filter(|(level, _)| level == "SEVERE" || level == "WARNING")
        .collect();
    assert!(console.is_empty(), "console messages: {console:?}");
}

#[test]
fn the_page_draws_the_model_and_its_sliders_move_skin_and_skull() {
    let (_dir, model, server) = serve_phantom();
    let Some(browser) = open(&server.url) else {
        return;
    };
    let artefacts = artefacts();

    let canvas = browser.element_screenshot("#view");
    save(&artefacts, "canvas.png", &canvas);
    let (fraction, colours) = drawn_fraction(&canvas);
    assert!(
        fraction > 0.05 && colours > 50,
        "the canvas looks blank: {:.1} % drawn, {colours} colours",
        100.0 * fraction
    );

    let ml = &model.multilinear;
    let split = 3 * ml.n_skin;
    let eq5 = |c_skull: &[f64], c_fstt: &[f64]| -> Vec<f64> {
        ml.evaluate(
            &ml.weights_skull(c_skull).unwrap(),
            &ml.weights_fstt(c_fstt).unwrap(),
        )
        .into_iter()
        .map(f64::from)
        .collect()
    };
    let start = positions(&browser);
    assert!(max_difference(&start, &eq5(&[], &[])) < 1e-3);

    move_slider(&browser, "fstt-0", 1.5);
    let thicker = positions(&browser);
    let skin_moved = max_difference(&thicker[..split], &start[..split]);
    let skull_moved = max_difference(&thicker[split..], &start[split..]);
    assert!(skin_moved > 0.5, "the skin moved {skin_moved} mm");
    assert!(skull_moved <= 1e-4, "the skull moved {skull_moved} mm");
    assert!(max_difference(&thicker, &eq5(&[], &[1.5])) < 1e-3);

    // A second move along the same slider is computed in the page from the kept derivative
    // (no request), still Eq. 5, and its timing marks are there.
    move_slider(&browser, "fstt-0", 2.25);
    let timings = browser.execute("return window.cranioViewer.timings;");
    assert_eq!(timings["path"], "page", "{timings}");
    assert_eq!(timings["fetch"].as_f64(), Some(0.0), "{timings}");
    let mark = |name: &str| timings[name].as_f64().unwrap_or(f64::NAN);
    for name in ["positions", "update", "draw"] {
        assert!(
            mark(name) >= 0.0 && mark(name) <= mark("total"),
            "{name} within the move's total: {timings}"
        );
    }
    let thickest = positions(&browser);
    let skull_moved = max_difference(&thickest[split..], &start[split..]);
    assert!(skull_moved <= 1e-4, "the skull moved {skull_moved} mm");
    assert!(max_difference(&thickest, &eq5(&[], &[2.25])) < 1e-3);
    move_slider(&browser, "fstt-0", 1.5);
    assert!(max_difference(&positions(&browser), &thicker) < 1e-3);

    move_slider(&browser, "skull-0", -1.0);
    let narrower = positions(&browser);
    let skin_moved = max_difference(&narrower[..split], &thicker[..split]);
    let skull_moved = max_difference(&narrower[split..], &thicker[split..]);
    assert!(skin_moved > 0.5, "the skin moved {skin_moved} mm");
    assert!(skull_moved > 0.5, "the skull moved {skull_moved} mm");
    assert!(max_difference(&narrower, &eq5(&[-1.0], &[1.5])) < 1e-3);

    let command = browser.execute("return window.cranioViewer.commandLine();");
    let command = command.as_str().unwrap_or_default();
    assert!(
        command.contains("--skull-sigma -1,0 --fstt-sigma 1.5,0"),
        "{command}"
    );
    // The skin.ply download is the skin on the screen.
    let url = browser.execute("return window.cranioViewer.meshUrl('skin');");
    let url = url.as_str().expect("a URL");
    let download = request(server.address, "GET", url, &[], b"").expect("a response");
    assert_eq!(download.status, 200, "{url}: {}", download.text());
    let skin = cranio::io::ply::parse(&download.body, "skin.ply").unwrap();
    let skin: Vec<f64> = skin.positions.iter().flat_map(|p| p.to_array()).collect();
    assert!(max_difference(&skin, &narrower[..split]) < 1e-3);
    save(&artefacts, "page.png", &browser.screenshot());
    assert_no_errors(&browser);
}

/// Pixels that differ between two equally sized RGB(A) PNGs.
fn changed_pixels(a: &[u8], b: &[u8]) -> usize {
    let decode = |bytes: &[u8]| {
        let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .expect("a PNG");
        let mut buffer = vec![0; reader.output_buffer_size().expect("a PNG size")];
        let info = reader.next_frame(&mut buffer).expect("a PNG frame");
        buffer.truncate(info.buffer_size());
        (buffer, info.color_type.samples())
    };
    let ((a, channels), (b, _)) = (decode(a), decode(b));
    assert_eq!(a.len(), b.len(), "equally sized screenshots");
    a.chunks_exact(channels)
        .zip(b.chunks_exact(channels))
        .filter(|(p, q)| p != q)
        .count()
}

#[test]
fn the_reconstruction_mode_shows_the_estimate_its_figures_and_variants() {
    let (_dir, _model, _folder, server) = serve_phantom_reconstruction();
    let Some(browser) = open(&server.url) else {
        return;
    };
    let state = browser.execute("return window.cranioViewer.reconstruction();");
    assert_eq!(state["active"], true);
    assert_eq!(state["shown"], "skin.ply");
    let figures = state["figures"].as_str().unwrap_or_default();
    assert!(
        figures.contains(&format!("fit RMS {RECONSTRUCTION_RMS:.3} mm")),
        "{figures}"
    );
    assert!(figures.contains("p95 2.500 mm"), "{figures}");
    let fitted = browser.element_screenshot("#view");
    let (fraction, _) = drawn_fraction(&fitted);
    assert!(fraction > 0.05, "the canvas looks blank");

    let clicked = browser.execute_async(
        "document.querySelector('#variants button:last-child').click();
         window.cranioViewer.idle().then(() => done(window.cranioViewer.reconstruction().shown));",
    );
    assert_eq!(clicked, "skin_fstt_+2.00.ply");
    let variant = browser.element_screenshot("#view");
    save(&artefacts(), "reconstruction.png", &variant);
    let changed = changed_pixels(&fitted, &variant);
    assert!(
        changed > 100,
        "the variant looks like the fitted skin ({changed} pixels differ)"
    );
    assert_no_errors(&browser);
}

/// Pixels of an RGB(A) PNG whose colour satisfies `is_counted`.
fn count_pixels(png_bytes: &[u8], is_counted: impl Fn([i32; 3]) -> bool) -> usize {
    let mut reader = png::Decoder::new(std::io::Cursor::new(png_bytes))
        .read_info()
        .expect("a PNG");
    let mut buffer = vec![0; reader.output_buffer_size().expect("a PNG size")];
    let info = reader.next_frame(&mut buffer).expect("a PNG frame");
    buffer[..info.buffer_size()]
        .chunks_exact(info.color_type.samples())
        .filter(|p| is_counted([0, 1, 2].map(|k| i32::from(p[k]))))
        .count()
}

/// Sets the reconstruction's colour mode (`none`, `distance`, `sigma`) and returns the canvas.
fn show_colors(browser: &Browser, mode: &str) -> Vec<u8> {
    let script = format!(
        "const select = document.getElementById('color-mode');
         select.value = '{mode}';
         select.dispatchEvent(new Event('change'));
         window.cranioViewer.idle().then(() => done(select.value));"
    );
    assert_eq!(browser.execute_async(&script), mode);
    browser.element_screenshot("#view")
}

#[test]
fn the_reconstruction_colours_its_distances_to_the_scan_and_its_sigma() {
    let (_dir, model, _folder, server) = serve_phantom_reconstruction();
    let Some(browser) = open(&server.url) else {
        return;
    };
    let state = browser.execute("return window.cranioViewer.reconstruction();");
    assert_eq!(state["colorMode"], "distance", "{state}");
    // The scan is the skull moved by 1 mm: every skull vertex lies within 1 mm of it, and those
    // whose normal is along x at 1 mm.
    let range = |state: &serde_json::Value| -> (f64, f64) {
        let range = &state["colorRange"];
        (
            range[0].as_f64().unwrap_or(f64::NAN),
            range[1].as_f64().unwrap_or(f64::NAN),
        )
    };
    let (low, high) = range(&state);
    assert!(
        low >= 0.0 && high <= 1.0 + 1e-4 && high > 0.9,
        "distances {low} – {high} mm"
    );
    let bar = state["colorBar"].as_str().unwrap_or_default();
    assert!(bar.starts_with("00.751.52.25≥ 3 mm"), "colour bar {bar:?}");
    // Only the skull in view: bone colour, then blue (≤ 1 mm of 3), then σ's yellow to red.
    browser.execute(
        "for (const id of ['show-skin', 'show-scan']) {
           const box = document.getElementById(id);
           box.checked = false;
           box.dispatchEvent(new Event('input'));
         }",
    );
    let is_blue = |p: [i32; 3]| p[2] > p[0] + 60;
    let is_warm = |p: [i32; 3]| p[0] > p[2] + 120;
    let plain = show_colors(&browser, "none");
    let distance = show_colors(&browser, "distance");
    save(&artefacts(), "distance.png", &distance);
    let sigma = show_colors(&browser, "sigma");
    save(&artefacts(), "sigma.png", &sigma);
    let total = count_pixels(&plain, |_| true) as f64;
    let share = |png: &[u8], is: &dyn Fn([i32; 3]) -> bool| count_pixels(png, is) as f64 / total;
    assert!(share(&plain, &is_blue) < 0.001 && share(&plain, &is_warm) < 0.001);
    assert!(
        share(&distance, &is_blue) > 0.05,
        "the distance colours are not blue"
    );
    assert!(
        share(&sigma, &is_warm) > 0.05,
        "the σ colours are not yellow to red"
    );
    let state = browser.execute("return window.cranioViewer.reconstruction();");
    let expected = reconstruction_sigma(model.multilinear.n_skull);
    let (low, high) = range(&state);
    let (min, max) = expected
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    assert!(
        (low - min).abs() < 1e-5 && (high - max).abs() < 1e-5,
        "σ {low} – {high} mm"
    );
    assert_no_errors(&browser);
}

#[test]
fn an_uploaded_face_scan_is_fitted_with_the_clis_rms() {
    let (dir, model, server) = serve_phantom();
    let scan = write_face_scan(dir.path(), &model);
    // The CLI's fit of the same scan.
    let out = dir.path().join("cli");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_cranio"))
        .args(["skull-from-face", "--json", "--model"])
        .arg(dir.path().join("phantom.cranio"))
        .arg("--face")
        .arg(&scan)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let cli_rms = summary["rms_mm"].as_f64().expect("the CLI's rms_mm");

    let Some(browser) = open(&server.url) else {
        return;
    };
    browser.send_keys("#fit-file", scan.to_str().expect("a UTF-8 path"));
    let result = browser.execute_async(
        "window.cranioViewer.lastFit().then((r) => window.cranioViewer.idle().then(() => done(r)));",
    );
    let page_rms = result["rms_mm"].as_f64().expect("the page's fit result");
    assert_eq!(format!("{page_rms:.3}"), format!("{cli_rms:.3}"));
    let state = browser.execute("return window.cranioViewer.reconstruction();");
    assert_eq!(state["active"], true);
    let figures = state["figures"].as_str().unwrap_or_default();
    assert!(
        figures.contains(&format!("fit RMS {cli_rms:.3} mm")),
        "{figures}"
    );
    save(
        &artefacts(),
        "upload.png",
        &browser.element_screenshot("#view"),
    );

    // The weight change (§6.3) moves the scan and the fitted skin, never the skull; at 0 σ it
    // is the fit again.
    let shown = |role: &str| -> Vec<f64> {
        let value = browser.execute(&format!(
            "return window.cranioViewer.reconstructionPositions('{role}');"
        ));
        let values = value
            .as_array()
            .unwrap_or_else(|| panic!("{role}: {value}"));
        values
            .iter()
            .map(|v| v.as_f64().expect("a number"))
            .collect()
    };
    let set_weight = |sigma: f64| {
        let script = format!(
            "const range = document.getElementById('weight-change');
             range.value = '{sigma}';
             range.dispatchEvent(new Event('input', {{bubbles: true}}));
             window.cranioViewer.idle().then(() => done(window.cranioViewer.reconstruction()));"
        );
        let state = browser.execute_async(&script);
        assert_eq!(state["weightChange"].as_f64(), Some(sigma), "{state}");
    };
    let (scan, skin, skull) = (shown("scan"), shown("skin"), shown("skull"));
    set_weight(2.0);
    let skin_moved = max_difference(&shown("skin"), &skin);
    let scan_moved = max_difference(&shown("scan"), &scan);
    assert!(skin_moved > 0.5, "the skin moved {skin_moved} mm");
    assert!(scan_moved > 0.5, "the scan moved {scan_moved} mm");
    assert!(
        max_difference(&shown("skull"), &skull) <= 1e-4,
        "the skull moved"
    );
    set_weight(0.0);
    assert!(
        max_difference(&shown("skin"), &skin) < 1e-3,
        "0 σ is not the fitted skin"
    );
    assert!(
        max_difference(&shown("scan"), &scan) < 1e-3,
        "0 σ is not the scan"
    );
    assert_no_errors(&browser);
}

#[test]
fn a_killed_browser_mid_fit_leaves_no_fit_thread_or_temp_file() {
    let dir = tempfile::tempdir().unwrap();
    let (server, model, temp) = view_support::Server::start_isolated(dir.path());
    let idle_threads = server.threads();
    let scan = write_face_scan(dir.path(), &model);
    let Some(mut browser) = open(&server.url) else {
        return;
    };
    browser.send_keys("#fit-file", scan.to_str().expect("a UTF-8 path"));
    let started = browser.execute_async(
        "const status = document.getElementById('fit-status');
         const wait = () => status.textContent.startsWith('fit iteration')
           ? done(status.textContent) : setTimeout(wait, 20);
         wait();",
    );
    assert!(
        started.as_str().is_some(),
        "the fit did not start: {started}"
    );
    assert!(browser.kill_browser() > 0, "no browser process to kill");

    // The fit is cancelled: once the server takes the next fit (one at a time), no
    // reconstruction has appeared; then that client leaves too. The fits' threads end and
    // nothing is left in the server's temp folder.
    let token = format!("x-cranio-token: {}", server.token);
    let raw = view_support::raw(
        server.address,
        "POST",
        "/api/fit?kind=face&name=b.ply",
        &[&token],
        &std::fs::read(&scan).unwrap(),
    );
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        use std::io::{Read, Write};
        let mut stream = std::net::TcpStream::connect(server.address).unwrap();
        stream.write_all(&raw).unwrap();
        let mut seen = Vec::new();
        let mut buffer = [0u8; 4096];
        while !String::from_utf8_lossy(&seen).contains("\r\n\r\n") {
            let n = stream.read(&mut buffer).unwrap();
            assert!(n > 0, "no answer to the next fit");
            seen.extend_from_slice(&buffer[..n]);
        }
        if String::from_utf8_lossy(&seen).starts_with("HTTP/1.1 429") {
            assert!(
                std::time::Instant::now() < deadline,
                "the killed browser's fit holds the server"
            );
            std::thread::sleep(std::time::Duration::from_millis(50));
            continue;
        }
        assert!(
            String::from_utf8_lossy(&seen).starts_with("HTTP/1.1 200"),
            "{}",
            String::from_utf8_lossy(&seen)
        );
        let shown = request(server.address, "GET", "/api/reconstruction", &[&token], b"").unwrap();
        assert_eq!(shown.status, 404, "the killed browser's fit was shown");
        break;
    }
    if let Some(idle) = idle_threads {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(40);
        while server.threads().unwrap_or(0) > idle + 2 && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(200));
        }
        let threads = server.threads().unwrap_or(0);
        assert!(
            threads <= idle + 2,
            "{threads} threads left, {idle} at start (+ 2 rayon)"
        );
    }
    let left: Vec<_> = std::fs::read_dir(&temp).unwrap().collect();
    assert!(left.is_empty(), "temp files left: {left:?}");
}
