//! The viewer's routes: the page and its assets, and the `/api/` calls it makes.
//!
//! - `GET /api/model`: JSON description (vertex and face counts, modes, σ coordinates, the model
//!   path for the `cranio instance` command line);
//! - `GET /api/faces`: the skin faces then the skull faces, u32 little-endian triples;
//! - `POST /api/evaluate` with `{"c_skull":[…],"c_fstt":[…]}` (σ units, missing ones 0): Eq. 5 as
//!   `d_vert` f32 little-endian values (skin first, mm), `application/octet-stream`; the headers
//!   `x-eval-path` and `x-eval-seconds` say how it was computed and how long it took;
//! - `POST /api/direction` with `{"c_skull":[…],"c_fstt":[…],"mode":"skull"|"fstt","index":k}`:
//!   Eq. 5 at those coordinates, then its derivative along that mode's coordinate `k` with all
//!   others fixed (`2 · d_vert` f32 values: positions, then mm per σ), so that the positions at
//!   `c_k + t` are `X + t·D` exactly (Eq. 5 is affine in one mode's weights); same headers;
//! - `GET /api/mesh.ply?part=skull|skin&c_skull=…&c_fstt=…`: that mesh of Eq. 5 as a binary PLY
//!   download;
//! - with `--reconstruction`: `GET /api/reconstruction` (its meshes, fit and report figures),
//!   `GET /api/reconstruction/mesh?index=i` (positions f32, faces u32, then, as its summary's
//!   `has_distance` / `has_sigma` say, the distances to the scan and the σ, f32 per vertex) and
//!   `GET /api/reconstruction/mesh.ply?index=i`;
//! - `POST /api/reconstruction/weight` with `{"sigma":D}`: the §6.3 weight change of the
//!   reconstruction's face scan (`weight.rs`);
//! - `POST /api/fit?kind=face|skull&name=FILE`: fit an uploaded scan (`fit.rs`), which then
//!   becomes the reconstruction.
//!
//! Bad requests get a 4xx with a one-line reason: 400 (malformed JSON), 413 (body over
//! [`MAX_BODY_BYTES`]), 422 (parameters out of range), 404 (unknown route), 405 (wrong method).

use super::evaluator::{CachedEvaluator, Evaluation, Mode};
use super::guard::{self, reject, Guard};
use super::reconstruction::Reconstruction;
use axum::body::Bytes;
use axum::extract::rejection::QueryRejection;
use axum::extract::{DefaultBodyLimit, Query, State};
use axum::http::{header, HeaderValue, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use cranio::io::{Precision, WriteOptions};
use cranio::model::CranioModel;
use cranio::multilinear::MultilinearModel;
use cranio::{DVec3, TriMesh};
use serde::Deserialize;
use serde_json::json;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, RwLock};

/// The largest request body accepted.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// The largest |c| accepted, in σ.
pub const MAX_SIGMA: f64 = 10.0;

const PAGE: &str = include_str!("page.html");
const SCRIPT: &str = include_str!("viewer.js");
const RECONSTRUCTION_SCRIPT: &str = include_str!("reconstruction.js");
const STYLE: &str = include_str!("viewer.css");

/// The page may load only its own script and style, and talk only to this server.
const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; \
     style-src 'self'; connect-src 'self'; img-src 'self' data: blob:; frame-ancestors 'none'";

/// What the handlers share.
pub struct AppState {
    pub(super) model: CranioModel,
    model_path: String,
    reconstruction: RwLock<Option<Arc<Reconstruction>>>,
    evaluator: Mutex<CachedEvaluator>,
    /// Set while an uploaded scan is being fitted (`fit.rs`).
    pub(super) fitting: Arc<AtomicBool>,
    /// The largest upload accepted, bytes.
    max_upload: usize,
}

impl AppState {
    pub fn new(
        model: CranioModel,
        model_path: String,
        reconstruction: Option<Reconstruction>,
        max_upload: usize,
    ) -> Self {
        AppState {
            model,
            model_path,
            reconstruction: RwLock::new(reconstruction.map(Arc::new)),
            evaluator: Mutex::new(CachedEvaluator::default()),
            fitting: Arc::new(AtomicBool::new(false)),
            max_upload,
        }
    }

    /// The reconstruction shown, if any.
    pub(super) fn reconstruction(&self) -> Option<Arc<Reconstruction>> {
        let shown = self.reconstruction.read();
        shown.unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Replaces the reconstruction shown (after an upload's fit).
    pub(super) fn set_reconstruction(&self, reconstruction: Reconstruction) {
        let mut shown = self
            .reconstruction
            .write()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        *shown = Some(Arc::new(reconstruction));
    }
}

/// The router with the guard in front of every route.
pub fn router(state: Arc<AppState>, guard: Arc<Guard>) -> Router {
    let upload_limit = DefaultBodyLimit::max(state.max_upload);
    Router::new()
        .route("/", get(page))
        .route("/viewer.js", get(script))
        .route("/reconstruction.js", get(reconstruction_script))
        .route("/viewer.css", get(style))
        .route("/api/model", get(model_info))
        .route("/api/faces", get(faces))
        .route("/api/evaluate", post(evaluate))
        .route("/api/direction", post(direction))
        .route("/api/mesh.ply", get(mesh_ply))
        .route("/api/reconstruction", get(reconstruction_info))
        .route("/api/reconstruction/mesh", get(reconstruction_mesh))
        .route("/api/reconstruction/mesh.ply", get(reconstruction_ply))
        .route(
            "/api/reconstruction/weight",
            post(super::weight::weight_change),
        )
        .route("/api/fit", post(super::fit::fit).layer(upload_limit))
        .fallback(unknown_route)
        .method_not_allowed_fallback(wrong_method)
        .with_state(state)
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(axum::middleware::from_fn_with_state(guard, guard::check))
}

/// A response with `content_type` and headers that keep it out of caches and frames.
fn asset(content_type: &'static str, body: &'static str) -> Response {
    let mut response = ([(header::CONTENT_TYPE, content_type)], body).into_response();
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CONTENT_SECURITY_POLICY),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    // The URL carries the token: never send it on.
    headers.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    response
}

async fn page() -> Response {
    asset("text/html; charset=utf-8", PAGE)
}

async fn script() -> Response {
    asset("text/javascript; charset=utf-8", SCRIPT)
}

async fn reconstruction_script() -> Response {
    asset("text/javascript; charset=utf-8", RECONSTRUCTION_SCRIPT)
}

async fn style() -> Response {
    asset("text/css; charset=utf-8", STYLE)
}

async fn unknown_route(uri: Uri) -> Response {
    reject(
        StatusCode::NOT_FOUND,
        format!("no such route: {}", uri.path()),
    )
}

async fn wrong_method(method: axum::http::Method, uri: Uri) -> Response {
    reject(
        StatusCode::METHOD_NOT_ALLOWED,
        format!("{method} is not allowed on {}", uri.path()),
    )
}

async fn model_info(State(state): State<Arc<AppState>>) -> Response {
    let ml = &state.model.multilinear;
    axum::Json(json!({
        "model": state.model_path,
        "n_skin": ml.n_skin,
        "n_skull": ml.n_skull,
        "skin_faces": state.model.skin_faces.len(),
        "skull_faces": state.model.skull_faces.len(),
        "r_skull": ml.r_skull,
        "r_fstt": ml.r_fstt,
        "skull_coordinates": ml.skull_coordinates(),
        "fstt_coordinates": ml.fstt_coordinates(),
        "has_design": ml.design_skull.is_some() && ml.design_fstt.is_some(),
        "max_sigma": MAX_SIGMA,
        "has_reconstruction": state.reconstruction().is_some(),
        "max_upload": state.max_upload,
    }))
    .into_response()
}

/// `bytes` as a binary response.
pub(super) fn binary(bytes: Vec<u8>) -> Response {
    (
        [
            (header::CONTENT_TYPE, "application/octet-stream"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        bytes,
    )
        .into_response()
}

async fn faces(State(state): State<Arc<AppState>>) -> Response {
    let model = &state.model;
    let bytes = model
        .skin_faces
        .iter()
        .chain(&model.skull_faces)
        .flatten()
        .flat_map(|i| i.to_le_bytes())
        .collect();
    binary(bytes)
}

/// The body of `POST /api/evaluate`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EvaluateRequest {
    #[serde(default)]
    c_skull: Vec<f64>,
    #[serde(default)]
    c_fstt: Vec<f64>,
}

/// Checks one coordinate vector: at most `max` values, each finite and within ±[`MAX_SIGMA`].
fn check_coordinates(name: &str, c: &[f64], max: usize) -> Result<(), String> {
    if c.len() > max {
        return Err(format!("{name}: {} values, the model has {max}", c.len()));
    }
    match c.iter().position(|v| !v.is_finite() || v.abs() > MAX_SIGMA) {
        Some(i) => Err(format!(
            "{name}[{i}] = {}: not a number within ±{MAX_SIGMA} σ",
            c[i]
        )),
        None => Ok(()),
    }
}

/// The weights of the σ coordinates `c_skull`, `c_fstt`, or the one-line reason they are not
/// acceptable.
fn weights_of(state: &AppState, c_skull: &[f64], c_fstt: &[f64]) -> Result<Weights, String> {
    let ml = &state.model.multilinear;
    check_coordinates("c_skull", c_skull, ml.skull_coordinates())?;
    check_coordinates("c_fstt", c_fstt, ml.fstt_coordinates())?;
    let w_skull = ml.weights_skull(c_skull).map_err(|e| e.to_string())?;
    let w_fstt = ml.weights_fstt(c_fstt).map_err(|e| e.to_string())?;
    Ok((w_skull, w_fstt))
}

/// `(w_skull, w_fstt)`.
type Weights = (Vec<f64>, Vec<f64>);

/// `work` with the shared [`CachedEvaluator`] and the model, on a blocking thread.
async fn with_evaluator<R: Send + 'static>(
    state: &Arc<AppState>,
    work: impl FnOnce(&mut CachedEvaluator, &MultilinearModel) -> R + Send + 'static,
) -> Result<R, Response> {
    let worker = Arc::clone(state);
    tokio::task::spawn_blocking(move || {
        let mut evaluator = worker
            .evaluator
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        work(&mut evaluator, &worker.model.multilinear)
    })
    .await
    .map_err(|_| reject(StatusCode::INTERNAL_SERVER_ERROR, "the evaluation failed"))
}

/// Eq. 5 at `weights`, through the shared [`CachedEvaluator`].
async fn evaluate_weights(state: &Arc<AppState>, weights: Weights) -> Result<Evaluation, Response> {
    with_evaluator(state, move |evaluator, model| {
        evaluator.evaluate(model, &weights.0, &weights.1)
    })
    .await
}

/// `body` as the JSON object `T` (not serde's sequence form of a struct, `[]`), or a 400 naming
/// the expected `shape`.
pub(super) fn parse_body<T: serde::de::DeserializeOwned>(
    body: &[u8],
    shape: &str,
) -> Result<T, Response> {
    let object = serde_json::from_slice::<serde_json::Map<String, serde_json::Value>>(body);
    object
        .and_then(|o| T::deserialize(serde_json::Value::Object(o)))
        .map_err(|error| {
            reject(
                StatusCode::BAD_REQUEST,
                format!("the body is not {shape}: {error}"),
            )
        })
}

/// `values` as an f32 little-endian `application/octet-stream` response with the headers
/// `x-eval-path` and `x-eval-seconds` of `evaluation`.
fn evaluation_response(evaluation: &Evaluation, values: impl Iterator<Item = f32>) -> Response {
    let mut response = binary(values.flat_map(f32::to_le_bytes).collect());
    let headers = response.headers_mut();
    headers.insert(
        "x-eval-path",
        HeaderValue::from_static(evaluation.path.name()),
    );
    if let Ok(value) = HeaderValue::from_str(&format!("{:.6}", evaluation.seconds)) {
        headers.insert("x-eval-seconds", value);
    }
    response
}

async fn evaluate(State(state): State<Arc<AppState>>, body: Bytes) -> Response {
    let request: EvaluateRequest = match parse_body(&body, r#"{"c_skull":[…],"c_fstt":[…]}"#) {
        Ok(request) => request,
        Err(response) => return response,
    };
    let weights = match weights_of(&state, &request.c_skull, &request.c_fstt) {
        Ok(weights) => weights,
        Err(reason) => return reject(StatusCode::UNPROCESSABLE_ENTITY, reason),
    };
    match evaluate_weights(&state, weights).await {
        Ok(evaluation) => evaluation_response(&evaluation, evaluation.positions.iter().copied()),
        Err(response) => response,
    }
}

/// The body of `POST /api/direction`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DirectionRequest {
    #[serde(default)]
    c_skull: Vec<f64>,
    #[serde(default)]
    c_fstt: Vec<f64>,
    mode: String,
    index: usize,
}

/// The weight change of one σ step of coordinate `index` of `mode` (`w(e_index) − w(0)`, the
/// map being affine), or the one-line reason there is no such coordinate.
pub(super) fn weight_step(state: &AppState, mode: Mode, index: usize) -> Result<Vec<f64>, String> {
    let ml = &state.model.multilinear;
    let count = match mode {
        Mode::Skull => ml.skull_coordinates(),
        Mode::Fstt => ml.fstt_coordinates(),
    };
    if index >= count {
        return Err(format!("index {index}: the mode has {count} coordinates"));
    }
    match mode {
        Mode::Skull => ml.skull_step(index),
        Mode::Fstt => ml.fstt_step(index),
    }
    .map_err(|e| e.to_string())
}

async fn direction(State(state): State<Arc<AppState>>, body: Bytes) -> Response {
    let shape = r#"{"c_skull":[…],"c_fstt":[…],"mode":"skull"|"fstt","index":k}"#;
    let request: DirectionRequest = match parse_body(&body, shape) {
        Ok(request) => request,
        Err(response) => return response,
    };
    let mode = match request.mode.as_str() {
        "skull" => Mode::Skull,
        "fstt" => Mode::Fstt,
        other => {
            return reject(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("mode {other:?}: not \"skull\" or \"fstt\""),
            )
        }
    };
    let checked = weights_of(&state, &request.c_skull, &request.c_fstt)
        .and_then(|weights| Ok((weights, weight_step(&state, mode, request.index)?)));
    let ((w_skull, w_fstt), dw) = match checked {
        Ok(checked) => checked,
        Err(reason) => return reject(StatusCode::UNPROCESSABLE_ENTITY, reason),
    };
    let along = with_evaluator(&state, move |evaluator, model| {
        evaluator.evaluate_along(model, &w_skull, &w_fstt, mode, &dw)
    })
    .await;
    match along {
        Ok((evaluation, derivative)) => {
            let values = evaluation.positions.iter().chain(&derivative).copied();
            evaluation_response(&evaluation, values)
        }
        Err(response) => response,
    }
}

/// The query of `GET /api/mesh.ply`: `part=skull|skin`, `c_skull=a,b,…`, `c_fstt=c,d,…`.
#[derive(Debug, Deserialize)]
struct MeshQuery {
    part: String,
    #[serde(default)]
    c_skull: String,
    #[serde(default)]
    c_fstt: String,
}

/// A comma-separated list of numbers (empty: none).
fn number_list(name: &str, text: &str) -> Result<Vec<f64>, String> {
    text.split(',')
        .filter(|word| !word.trim().is_empty())
        .map(|word| {
            word.trim()
                .parse::<f64>()
                .map_err(|_| format!("{name}: not a number: {word:?}"))
        })
        .collect()
}

/// `GET /api/mesh.ply?part=…&c_skull=…&c_fstt=…`: the skull or skin of Eq. 5 at those σ
/// coordinates as a binary PLY (template faces), for download.
async fn mesh_ply(
    State(state): State<Arc<AppState>>,
    query: Result<Query<MeshQuery>, QueryRejection>,
) -> Response {
    let query = match query {
        Ok(Query(query)) => query,
        Err(rejection) => return reject(StatusCode::BAD_REQUEST, rejection.body_text()),
    };
    let ml = &state.model.multilinear;
    let (range, faces) = match query.part.as_str() {
        "skin" => (0..ml.n_skin, &state.model.skin_faces),
        "skull" => (ml.n_skin..ml.n_skin + ml.n_skull, &state.model.skull_faces),
        other => {
            return reject(
                StatusCode::BAD_REQUEST,
                format!("part={other:?}: expected skull or skin"),
            )
        }
    };
    let weights = number_list("c_skull", &query.c_skull)
        .and_then(|c_skull| Ok((c_skull, number_list("c_fstt", &query.c_fstt)?)))
        .and_then(|(c_skull, c_fstt)| weights_of(&state, &c_skull, &c_fstt));
    let weights = match weights {
        Ok(weights) => weights,
        Err(reason) => return reject(StatusCode::UNPROCESSABLE_ENTITY, reason),
    };
    let evaluation = match evaluate_weights(&state, weights).await {
        Ok(evaluation) => evaluation,
        Err(response) => return response,
    };
    let positions = evaluation.positions[3 * range.start..3 * range.end]
        .chunks_exact(3)
        .map(|p| DVec3::new(p[0].into(), p[1].into(), p[2].into()))
        .collect();
    ply_download(
        &TriMesh::new(positions, faces.clone()),
        &format!("{}.ply", query.part),
    )
}

/// `mesh` as a binary PLY (f32 positions) to be saved as `file_name`.
fn ply_download(mesh: &TriMesh, file_name: &str) -> Response {
    let options = WriteOptions {
        precision: Precision::F32,
        ..WriteOptions::default()
    };
    let mut bytes = Vec::new();
    if cranio::io::ply::write(&mut bytes, mesh, &options).is_err() {
        return reject(
            StatusCode::INTERNAL_SERVER_ERROR,
            "the PLY could not be written",
        );
    }
    let mut response = binary(bytes);
    let file_name: String = file_name
        .chars()
        .filter(|c| c.is_ascii_graphic() && *c != '"' && *c != '\\')
        .collect();
    let disposition = format!("attachment; filename=\"{file_name}\"");
    if let Ok(value) = HeaderValue::from_str(&disposition) {
        response
            .headers_mut()
            .insert(header::CONTENT_DISPOSITION, value);
    }
    response
}

async fn reconstruction_info(State(state): State<Arc<AppState>>) -> Response {
    match state.reconstruction() {
        Some(reconstruction) => {
            let mut summary = reconstruction.summary();
            summary["weight_change"] = super::weight::is_available(&reconstruction).into();
            axum::Json(summary).into_response()
        }
        None => reject(
            StatusCode::NOT_FOUND,
            "no reconstruction (start cranio view with --reconstruction DIR)",
        ),
    }
}

/// The query of the reconstruction's mesh routes: `index` into its mesh list.
#[derive(Debug, Deserialize)]
struct MeshIndex {
    index: usize,
}

/// The reconstruction and the index of its mesh `query.index`, or the 4xx saying why not.
fn reconstruction_part(
    state: &AppState,
    query: Result<Query<MeshIndex>, QueryRejection>,
) -> Result<(Arc<Reconstruction>, usize), Response> {
    let Query(query) = query.map_err(|r| reject(StatusCode::BAD_REQUEST, r.body_text()))?;
    let reconstruction = state
        .reconstruction()
        .ok_or_else(|| reject(StatusCode::NOT_FOUND, "no reconstruction"))?;
    if query.index < reconstruction.meshes.len() {
        return Ok((reconstruction, query.index));
    }
    Err(reject(
        StatusCode::NOT_FOUND,
        format!(
            "index={}: the reconstruction has {} meshes",
            query.index,
            reconstruction.meshes.len()
        ),
    ))
}

/// `GET /api/reconstruction/mesh?index=i`: positions (`3·#V` f32) then faces (`3·#F` u32),
/// little-endian; the counts are in `GET /api/reconstruction`.
async fn reconstruction_mesh(
    State(state): State<Arc<AppState>>,
    query: Result<Query<MeshIndex>, QueryRejection>,
) -> Response {
    match reconstruction_part(&state, query) {
        Ok((reconstruction, index)) => {
            let part = &reconstruction.meshes[index];
            let mesh = &part.mesh;
            let positions = mesh
                .positions
                .iter()
                .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
                .flat_map(f32::to_le_bytes);
            let faces = mesh.faces.iter().flatten().flat_map(|i| i.to_le_bytes());
            let values = [&part.distance_mm, &part.sigma_mm]
                .into_iter()
                .flatten()
                .flatten()
                .flat_map(|&v| (v as f32).to_le_bytes());
            binary(positions.chain(faces).chain(values).collect())
        }
        Err(response) => response,
    }
}

/// `GET /api/reconstruction/mesh.ply?index=i`: that mesh as a PLY download.
async fn reconstruction_ply(
    State(state): State<Arc<AppState>>,
    query: Result<Query<MeshIndex>, QueryRejection>,
) -> Response {
    match reconstruction_part(&state, query) {
        Ok((reconstruction, index)) => {
            let part = &reconstruction.meshes[index];
            ply_download(&part.mesh, &part.name)
        }
        Err(response) => response,
    }
}
