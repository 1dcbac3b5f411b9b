//! What the `cranio view` tests share: a small phantom model, the server as a child process, and
//! a minimal HTTP/1.1 client (raw requests, so that tests can send malformed ones).

#![allow(dead_code)] // each test binary uses a part

pub mod webdriver;

use cranio::model::CranioModel;
use cranio::multilinear::{DataTensor, HosvdOptions, MultilinearModel};
use cranio::phantom::{built_in_template, TemplateOptions};
use cranio::DVec3;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// The ±2 full factorial design of two coordinates.
const DESIGN: [[f64; 2]; 4] = [[-2.0, -2.0], [2.0, -2.0], [-2.0, 2.0], [2.0, 2.0]];

/// Smooth skull shape modes at `p` (mm): a width change and a vertical wave.
fn skull_modes(p: DVec3) -> [DVec3; 2] {
    [
        DVec3::new(0.03 * p.x, 0.0, 0.01 * p.z),
        DVec3::new(0.0, 3.0 * (p.x / 40.0).sin(), 2.0 * (p.y / 50.0).cos()),
    ]
}

/// A §5.1-like model on the coarse built-in template: 2 skull × 2 FSTT coordinates on a ±2
/// design; the skull of sample (a, b) depends on a only, the skin follows the skull and moves
/// along its normals by the FSTT coordinates (uniform and front-to-back thickness, with a small
/// skull × FSTT coupling).
pub fn phantom_model() -> CranioModel {
    let template = built_in_template(&TemplateOptions::coarse());
    let skin_normals = template.skin.vertex_normals();
    let (skin, skull) = (&template.skin.positions, &template.skull.positions);
    let flat = |points: &[DVec3]| -> Vec<f32> {
        points
            .iter()
            .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect()
    };
    let sample = |a: [f64; 2], b: [f64; 2]| -> Vec<f32> {
        let moved = |p: &DVec3| {
            let m = skull_modes(*p);
            *p + a[0] * m[0] + a[1] * m[1]
        };
        let skin_points: Vec<DVec3> = skin
            .iter()
            .zip(&skin_normals)
            .map(|(p, n)| {
                let thickness = 1.5 * b[0] + b[1] * (p.z / 60.0) + 0.2 * a[0] * b[0];
                moved(p) + thickness * *n
            })
            .collect();
        let skull_points: Vec<DVec3> = skull.iter().map(moved).collect();
        let mut x = flat(&skin_points);
        x.extend(flat(&skull_points));
        x
    };
    let mean = sample([0.0; 2], [0.0; 2]);
    let samples = DESIGN
        .iter()
        .flat_map(|&a| DESIGN.iter().map(move |&b| (a, b)))
        .flat_map(|(a, b)| sample(a, b))
        .collect();
    let design: Vec<f64> = DESIGN.iter().flatten().copied().collect();
    let data = DataTensor {
        n_skin: skin.len(),
        n_skull: skull.len(),
        d_skull: DESIGN.len(),
        d_fstt: DESIGN.len(),
        mean,
        samples,
        c_skull: design.clone(),
        k_skull: 2,
        c_fstt: design,
        k_fstt: 2,
    };
    let mut multilinear = MultilinearModel::from_data(&data, &HosvdOptions::default())
        .expect("the phantom training set decomposes");
    multilinear.factor_skull();
    CranioModel {
        multilinear,
        linear: None,
        skin_faces: template.skin.faces,
        skull_faces: template.skull.faces,
        masks: template.masks,
        pca_skull: None,
        pca_head: None,
        pca_fstt: None,
        metadata: serde_json::Map::new(),
    }
}

/// The phantom model saved in a temp folder and `cranio view` serving it (keep the folder alive
/// while the server runs).
pub fn serve_phantom() -> (tempfile::TempDir, CranioModel, Server) {
    let dir = tempfile::tempdir().expect("a temp folder");
    let path = dir.path().join("phantom.cranio");
    let model = phantom_model();
    model.save(&path).expect("the phantom model is saved");
    let server = Server::start(&path);
    (dir, model, server)
}

/// The `rms_mm` of the reconstruction folder [`write_reconstruction`] makes.
pub const RECONSTRUCTION_RMS: f64 = 0.8137;

/// Writes a reconstruction folder as `face-from-skull --variants 2 --uncertainty` would, from
/// Eq. 5 of `model` at `c_skull = (1, 0)`, `c_fstt = 0` moved by 10 mm along x: `skull.ply`
/// (with `sigma_mm` = [`reconstruction_sigma`]), `skin.ply`, `skin_fstt_-2.00.ply`,
/// `skin_fstt_+2.00.ply`, `params.json` (naming `scan.ply` beside the folder, the skull shifted
/// by 1 mm more, as the input) and a compare `report.json`.
pub fn write_reconstruction(dir: &Path, model: &CranioModel) -> std::path::PathBuf {
    let ml = &model.multilinear;
    let folder = dir.join("reconstruction");
    std::fs::create_dir_all(&folder).unwrap();
    let instance = |c_fstt: f64, shift: f64| {
        let x = ml.evaluate(
            &ml.weights_skull(&[1.0]).unwrap(),
            &ml.weights_fstt(&[c_fstt]).unwrap(),
        );
        let points: Vec<DVec3> = x
            .chunks_exact(3)
            .map(|p| DVec3::new(p[0].into(), p[1].into(), p[2].into()) + DVec3::X * shift)
            .collect();
        let skin = cranio::TriMesh::new(points[..ml.n_skin].to_vec(), model.skin_faces.clone());
        let skull = cranio::TriMesh::new(points[ml.n_skin..].to_vec(), model.skull_faces.clone());
        (skin, skull)
    };
    let (skin, skull) = instance(0.0, 10.0);
    cranio::io::write_mesh(&folder.join("skin.ply"), &skin).unwrap();
    let sigma = reconstruction_sigma(skull.positions.len());
    let mut bytes = Vec::new();
    cranio::io::ply::write_with_scalars(
        &mut bytes,
        &skull,
        &Default::default(),
        &[("sigma_mm", &sigma)],
    )
    .unwrap();
    std::fs::write(folder.join("skull.ply"), bytes).unwrap();
    for value in [-2.0, 2.0] {
        let name = format!("skin_fstt_{value:+.2}.ply");
        cranio::io::write_mesh(&folder.join(name), &instance(value, 10.0).0).unwrap();
    }
    let scan = dir.join("scan.ply");
    cranio::io::write_mesh(&scan, &instance(0.0, 11.0).1).unwrap();
    let params = serde_json::json!({
        "model": "multilinear",
        "rms_mm": RECONSTRUCTION_RMS,
        "iterations": 7,
        "c_skull": [1.0, 0.0],
        "c_fstt": [0.0, 0.0],
        "variants": ["skin_fstt_-2.00.ply", "skin_fstt_+2.00.ply"],
        "input": {"skull": scan.display().to_string()},
    });
    std::fs::write(folder.join("params.json"), params.to_string()).unwrap();
    let report = serde_json::json!({"rms_mm": 1.5, "mean_mm": 1.25, "p95_mm": 2.5, "max_mm": 3.0});
    std::fs::write(folder.join("report.json"), report.to_string()).unwrap();
    folder
}

/// The `sigma_mm` of [`write_reconstruction`]'s skull: `2 + (i mod 100) / 100` mm at vertex i.
pub fn reconstruction_sigma(vertices: usize) -> Vec<f64> {
    (0..vertices)
        .map(|i| 2.0 + (i % 100) as f64 / 100.0)
        .collect()
}

/// A face scan of the phantom model: the skin of Eq. 5 at `c_skull = (0.5, -0.5)`,
/// `c_fstt = (0.8, 0)`, turned by 0.1 rad about y and moved by (5, -3, 8) mm, as `scan.ply` in
/// `dir`.
pub fn write_face_scan(dir: &Path, model: &CranioModel) -> std::path::PathBuf {
    let ml = &model.multilinear;
    let x = ml.evaluate(
        &ml.weights_skull(&[0.5, -0.5]).unwrap(),
        &ml.weights_fstt(&[0.8]).unwrap(),
    );
    let (sin, cos) = 0.1f64.sin_cos();
    let points: Vec<DVec3> = x[..3 * ml.n_skin]
        .chunks_exact(3)
        .map(|p| {
            let (px, py, pz) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            DVec3::new(cos * px + sin * pz, py, cos * pz - sin * px) + DVec3::new(5.0, -3.0, 8.0)
        })
        .collect();
    let path = dir.join("face.ply");
    cranio::io::write_mesh(
        &path,
        &cranio::TriMesh::new(points, model.skin_faces.clone()),
    )
    .unwrap();
    path
}

/// The phantom model and a [`write_reconstruction`] folder in a temp folder, and `cranio view
/// --reconstruction` serving them.
pub fn serve_phantom_reconstruction() -> (tempfile::TempDir, CranioModel, std::path::PathBuf, Server)
{
    let dir = tempfile::tempdir().expect("a temp folder");
    let model = phantom_model();
    let model_path = dir.path().join("phantom.cranio");
    model.save(&model_path).expect("the phantom model is saved");
    let folder = write_reconstruction(dir.path(), &model);
    let server = Server::start_with(
        &model_path,
        &[std::ffi::OsStr::new("--reconstruction"), folder.as_os_str()],
    );
    (dir, model, folder, server)
}

/// `cranio view` running on a model, killed when dropped.
pub struct Server {
    child: Child,
    pub address: SocketAddr,
    pub token: String,
    pub url: String,
}

impl Server {
    /// Starts `cranio view --model MODEL --port 0` and reads the URL it prints.
    pub fn start(model: &Path) -> Server {
        Server::start_with(model, &[])
    }

    /// [`Server::start`] with more arguments.
    pub fn start_with(model: &Path, extra: &[&std::ffi::OsStr]) -> Server {
        Server::start_with_env(model, extra, &[])
    }

    /// The phantom model saved in `dir` and served with its own temp folder (`dir/tmp`, returned,
    /// to see that nothing is left in it) and a two-thread rayon pool (a fixed thread count).
    pub fn start_isolated(dir: &Path) -> (Server, CranioModel, std::path::PathBuf) {
        let model = phantom_model();
        let model_path = dir.join("phantom.cranio");
        model.save(&model_path).unwrap();
        let temp = dir.join("tmp");
        std::fs::create_dir(&temp).unwrap();
        let server = Server::start_with_env(
            &model_path,
            &[],
            &[
                ("TMPDIR", temp.as_os_str()),
                ("RAYON_NUM_THREADS", std::ffi::OsStr::new("2")),
            ],
        );
        (server, model, temp)
    }

    /// [`Server::start_with`] with environment variables set for the server.
    pub fn start_with_env(
        model: &Path,
        extra: &[&std::ffi::OsStr],
        env: &[(&str, &std::ffi::OsStr)],
    ) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_cranio"))
            .args(["view", "--port", "0", "--model"])
            .arg(model)
            .args(extra)
            .envs(env.iter().copied())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("cranio view starts");
        let stdout = child.stdout.take().expect("piped stdout");
        let mut reader = BufReader::new(stdout);
        let mut line = String::new();
        reader
            .read_line(&mut line)
            .expect("cranio view prints its URL");
        // Keep reading (and so the pipe open) until the server ends.
        std::thread::spawn(move || std::io::copy(&mut reader, &mut std::io::sink()));
        let url = line
            .trim()
            .strip_prefix("cranio view: ")
            .unwrap_or_else(|| panic!("unexpected first line: {line:?}"))
            .to_owned();
        let rest = url.strip_prefix("http://").expect("an http URL");
        let (authority, query) = rest.split_once("/?token=").expect("a token in the URL");
        Server {
            child,
            address: authority.parse().expect("host:port"),
            token: query.to_owned(),
            url,
        }
    }

    /// The server process's thread count (Linux: /proc/PID/status), `None` elsewhere.
    pub fn threads(&self) -> Option<usize> {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).ok()?;
        status
            .lines()
            .find_map(|line| line.strip_prefix("Threads:"))
            .and_then(|count| count.trim().parse().ok())
    }

    /// Whether the server process is still running.
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A parsed HTTP response.
#[derive(Debug)]
pub struct Response {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Response {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }

    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
}

/// Sends `raw` (a whole request) to `address` and reads the response until the server closes
/// the connection or the content length is read. `None` if no response came (within 60 s).
pub fn raw_request(address: SocketAddr, raw: &[u8]) -> Option<Response> {
    let mut stream = TcpStream::connect_timeout(&address, Duration::from_secs(5)).ok()?;
    stream
        .set_read_timeout(Some(Duration::from_secs(60)))
        .ok()?;
    stream
        .set_write_timeout(Some(Duration::from_secs(10)))
        .ok()?;
    // The server may answer (413) and close before reading a huge body: write errors are fine.
    let _ = stream.write_all(raw);
    let mut data = Vec::new();
    let mut buffer = [0u8; 65536];
    loop {
        match stream.read(&mut buffer) {
            Ok(0) => break,
            Ok(n) => data.extend_from_slice(&buffer[..n]),
            Err(_) => break,
        }
        if let Some(response) = parse_response(&data, false) {
            return Some(response);
        }
    }
    parse_response(&data, true)
}

/// The response in `data` if it is complete: headers and `content-length` bytes of body, or,
/// when the connection has closed (`is_closed`), whatever body came (a streamed response's
/// chunks, undecoded).
fn parse_response(data: &[u8], is_closed: bool) -> Option<Response> {
    let end = data.windows(4).position(|w| w == b"\r\n\r\n")?;
    let head = std::str::from_utf8(&data[..end]).ok()?;
    let mut lines = head.split("\r\n");
    let status = lines.next()?.split(' ').nth(1)?.parse().ok()?;
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_owned(), v.trim().to_owned()))
        .collect();
    let length: Option<usize> = headers
        .iter()
        .find(|(n, _)| n.eq_ignore_ascii_case("content-length"))
        .and_then(|(_, v)| v.parse().ok());
    let body = match length {
        Some(length) => data.get(end + 4..end + 4 + length)?.to_vec(),
        None if is_closed => data[end + 4..].to_vec(),
        None => return None,
    };
    Some(Response {
        status,
        headers,
        body,
    })
}

/// The bytes of a request to `address` (with a correct Host header and `Connection: close`),
/// the given extra header lines (`"name: value"`) and body.
pub fn raw(
    address: SocketAddr,
    method: &str,
    path: &str,
    headers: &[&str],
    body: &[u8],
) -> Vec<u8> {
    let mut head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {address}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for header in headers {
        head.push_str(header);
        head.push_str("\r\n");
    }
    head.push_str("\r\n");
    let mut bytes = head.into_bytes();
    bytes.extend_from_slice(body);
    bytes
}

/// Sends [`raw`]`(…)` and reads the response.
pub fn request(
    address: SocketAddr,
    method: &str,
    path: &str,
    headers: &[&str],
    body: &[u8],
) -> Option<Response> {
    raw_request(address, &raw(address, method, path, headers, body))
}

/// Max |a − b| over two equally long slices.
pub fn max_difference(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "equally long");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// `f32` little-endian values of a binary body.
pub fn f32_values(body: &[u8]) -> Vec<f32> {
    body.chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}
