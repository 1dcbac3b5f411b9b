//! `cranio view` latency: per slider move, from the input event to the end of the frame that
//! shows the new positions (`gl.finish()` after the draw), in headless Chromium with SwiftShader,
//! beside the server's own Eq. 5 time for the same move.
//!
//! Models: a random core in the authors' layout (skin then skull, 24,574 + 69,122 vertices,
//! `d_vert` = 281,088) at each size of `--sizes` (default `7x4,64x32`); the meshes are grids, the
//! weights move along U's columns as for the authors' models. For each: 100 successive moves of
//! FSTT slider 1, then 100 of skull slider 1; medians printed. Run: `bench/view_latency.sh`
//! (not part of CI: the 64 × 32 core is 2.3 GB).

#[path = "../tests/view_support/mod.rs"]
mod view_support;

use cranio::model::CranioModel;
use cranio::multilinear::MultilinearModel;
use cranio::rng::Rng;
use std::collections::BTreeMap;
use view_support::webdriver::{browser_paths, Browser};
use view_support::Server;

/// The authors' mean skin and skull vertex counts.
const N_SKIN: usize = 24_574;
const N_SKULL: usize = 69_122;

/// Moves per slider.
const MOVES: usize = 100;

/// Moves per WebDriver call (each call must end within the session's script timeout).
const MOVES_PER_CALL: usize = 1;

/// `count` vertices on a `columns`-wide grid (spacing 1 mm, a gentle bump, offset in z) and
/// the triangles whose corners all exist.
fn grid(count: usize, z: f64) -> (Vec<f32>, Vec<[u32; 3]>) {
    let columns = (count as f64).sqrt().ceil() as usize;
    let positions = (0..count)
        .flat_map(|i| {
            let (x, y) = ((i % columns) as f64, (i / columns) as f64);
            let bump = 20.0 * (-((x - 80.0).powi(2) + (y - 80.0).powi(2)) / 4000.0).exp();
            [x as f32, y as f32, (z + bump) as f32]
        })
        .collect();
    let mut faces = Vec::new();
    for i in 0..count {
        let (right, down) = (i + 1, i + columns);
        if i % columns + 1 < columns && down + 1 < count {
            let quad = [i, right, down, down + 1].map(|v| v as u32);
            faces.push([quad[0], quad[2], quad[1]]);
            faces.push([quad[1], quad[2], quad[3]]);
        }
    }
    (positions, faces)
}

/// A random model of `r_skull × r_fstt` modes on the authors' vertex counts.
fn random_model(r_skull: usize, r_fstt: usize, seed: u64) -> CranioModel {
    let mut rng = Rng::new(seed);
    let (mut mean, skin_faces) = grid(N_SKIN, 0.0);
    let (skull_mean, skull_faces) = grid(N_SKULL, -10.0);
    mean.extend(skull_mean);
    let d_vert = mean.len();
    let (d_skull, d_fstt) = (r_skull + 1, r_fstt + 1);
    // Entries of U are ≈ 1/√d; scale the core so that a σ step moves vertices by millimetres.
    let scale = 2.0 * (d_skull * d_fstt) as f64 / ((r_skull * r_fstt) as f64).sqrt();
    let core = (0..d_vert * r_skull * r_fstt)
        .map(|_| (scale * rng.normal()) as f32)
        .collect();
    let mut u =
        |d: usize, r: usize| faer::Mat::from_fn(d, r, |_, _| rng.normal() / (d as f64).sqrt());
    let (u_skull, u_fstt) = (u(d_skull, r_skull), u(d_fstt, r_fstt));
    let multilinear =
        MultilinearModel::without_design(N_SKIN, N_SKULL, mean, core, u_skull, u_fstt);
    CranioModel {
        multilinear,
        linear: None,
        skin_faces,
        skull_faces,
        masks: BTreeMap::new(),
        pca_skull: None,
        pca_head: None,
        pca_fstt: None,
        metadata: serde_json::Map::new(),
    }
}

/// The median and the range of `values`.
fn summary(mut values: Vec<f64>) -> String {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    format!(
        "median {:7.2} ms (min {:.2}, max {:.2}, {n} moves)",
        values[n / 2],
        values[0],
        values[n - 1]
    )
}

/// Per move: the page's milliseconds (input event → end of the frame), the server's Eq. 5 at
/// the same coordinates (a separate `POST /api/evaluate` after the frame), the page's request
/// (0 when the page computed the move), positions, buffer uploads and draw, the largest
/// |page − server| coordinate difference (mm), 1 if the page computed the move itself, and the
/// time from the input event to its handler.
const COLUMNS: usize = 9;

/// `MOVES` moves of the range slider of `row`, one row of [`COLUMNS`] values per move.
fn measure(browser: &Browser, row: &str) -> Vec<[f64; COLUMNS]> {
    let mut moves = Vec::new();
    for call in 0..MOVES / MOVES_PER_CALL {
        let script = format!(
            "const range = document.querySelector('#{row} input[type=range]');
             const viewer = window.cranioViewer;
             const token = new URLSearchParams(location.search).get('token');
             (async () => {{
               const out = [];
               for (let i = 0; i < {MOVES_PER_CALL}; i++) {{
                 const k = {call} * {MOVES_PER_CALL} + i;
                 range.value = String((2 * Math.sin(0.37 * (k + 1))).toFixed(2));
                 range.dispatchEvent(new Event('input', {{bubbles: true}}));
                 await viewer.idle();
                 const t = viewer.timings;
                 const response = await fetch('/api/evaluate', {{method: 'POST',
                   headers: {{'x-cranio-token': token, 'content-type': 'application/json'}},
                   body: JSON.stringify(viewer.parameters())}});
                 const server = new Float32Array(await response.arrayBuffer());
                 const page = viewer.positionsView();
                 let difference = 0;
                 for (let j = 0; j < server.length; j++) {{
                   difference = Math.max(difference, Math.abs(page[j] - server[j]));
                 }}
                 out.push([t.total, 1000 * Number(response.headers.get('x-eval-seconds')),
                   t.fetch, t.positions, t.update, t.draw, difference,
                   t.path === 'page' ? 1 : 0, t.input]);
               }}
               return out;
             }})().then(done, (e) => done(String(e)));"
        );
        let result = browser.execute_async(&script);
        let rows = result
            .as_array()
            .unwrap_or_else(|| panic!("the page's moves: {result}"));
        for m in rows {
            let mut values = [f64::NAN; COLUMNS];
            for (k, value) in values.iter_mut().enumerate() {
                *value = m[k].as_f64().unwrap_or(f64::NAN);
            }
            moves.push(values);
        }
    }
    moves
}

/// `--sizes RxF,…` (default `7x4,64x32`) and `--query TEXT` appended to the page's URL (e.g.
/// `antialias=0`).
fn parse_args() -> (Vec<(usize, usize)>, String) {
    let mut args = std::env::args().skip(1);
    let (mut sizes, mut query) = ("7x4,64x32".to_owned(), String::new());
    while let Some(arg) = args.next() {
        if arg == "--sizes" {
            sizes = args.next().expect("--sizes RxF,…");
        } else if arg == "--query" {
            query = format!("&{}", args.next().expect("--query key=value"));
        }
    }
    let sizes = sizes
        .split(',')
        .map(|size| {
            let (s, f) = size.split_once('x').expect("sizes like 7x4");
            (
                s.parse().expect("a skull rank"),
                f.parse().expect("an FSTT rank"),
            )
        })
        .collect();
    (sizes, query)
}

fn main() {
    let (chromium, chromedriver) = match browser_paths() {
        Ok(paths) => paths,
        Err(reason) => {
            println!("view_latency: skipped: {reason}");
            return;
        }
    };
    let (sizes, query) = parse_args();
    println!(
        "cranio view latency: headless Chromium (SwiftShader), {N_SKIN} + {N_SKULL} vertices \
         (d_vert {}), {MOVES} moves per slider; page = input event → end of the frame; \
         page query {query:?}",
        3 * (N_SKIN + N_SKULL)
    );
    for (r_skull, r_fstt) in sizes {
        let dir = tempfile::tempdir().expect("a temp folder");
        let path = dir.path().join("random.cranio");
        random_model(r_skull, r_fstt, 7)
            .save(&path)
            .expect("the model is saved");
        let server = Server::start(&path);
        let browser = Browser::start(&chromium, &chromedriver);
        browser.navigate(&format!("{}{query}", server.url));
        // A single GL call of the loaded sandbox's SwiftShader has stalled for over 30 s.
        browser.set_script_timeout(600_000);
        let ready = browser.execute_async(
            "window.cranioViewer.ready.then(() => done('ready'), (e) => done(String(e)));",
        );
        assert_eq!(ready, serde_json::json!("ready"), "the page did not start");
        for (name, row) in [("FSTT slider 1", "fstt-0"), ("skull slider 1", "skull-0")] {
            let moves = measure(&browser, row);
            let column = |k: usize| moves.iter().map(|m| m[k]).collect::<Vec<f64>>();
            let size = format!("{r_skull} × {r_fstt}");
            println!("  {size:>7} {name:<15} page        {}", summary(column(0)));
            for (what, k) in [
                ("server Eq. 5", 1),
                ("to handler", 8),
                ("request", 2),
                ("positions", 3),
                ("buffers", 4),
                ("draw", 5),
            ] {
                println!("  {:23} {what:<11} {}", "", summary(column(k)));
            }
            // The targets: median ≤ 5 ms at 7 × 4, ≤ 30 ms at 64 × 32.
            let target = match (r_skull, r_fstt) {
                (7, 4) => Some(5.0),
                (64, 32) => Some(30.0),
                _ => None,
            };
            if let Some(target) = target {
                let mut page = column(0);
                page.sort_by(f64::total_cmp);
                let median = page[page.len() / 2];
                let verdict = if median <= target { "met" } else { "NOT met" };
                println!("  {:23} target median ≤ {target} ms: {verdict}", "");
            }
            let worst = (0..moves.len()).max_by(|&a, &b| moves[a][0].total_cmp(&moves[b][0]));
            if let Some(k) = worst {
                let m = &moves[k];
                println!(
                    "  {:23} slowest: move {} ({:.1} ms: request {:.1}, positions {:.1}, buffers \
                     {:.1}, draw {:.1})",
                    "",
                    k + 1,
                    m[0],
                    m[2],
                    m[3],
                    m[4],
                    m[5]
                );
            }
            let in_page = column(7).iter().filter(|&&p| p == 1.0).count();
            let difference = column(6).into_iter().fold(0.0, f64::max);
            println!(
                "  {:23} {in_page} of {} moves computed in the page; largest |page − server \
                 Eq. 5| {difference:.2e} mm",
                "",
                moves.len()
            );
        }
    }
}
