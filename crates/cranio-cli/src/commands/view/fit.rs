//! Upload and fit: a face or skull scan posted by the page is fitted with the model (§5.3, as
//! `skull-from-face` / `face-from-skull` with their default options) and becomes the viewer's
//! reconstruction.
//!
//! `POST /api/fit?kind=face|skull&name=FILE` with the file's bytes as the body (PLY, OBJ, STL or
//! OFF, from the name's extension; at most `--max-upload` bytes). The response is streamed as
//! one JSON object per line: `{"state":{"iteration":…,"rms_mm":…,"energy":…}}` for each
//! iteration as the fit yields it, then `{"done":{…params.json fields…}}` or `{"error":"…"}`.
//! One fit runs at a time; another request meanwhile gets 429. A malformed file is a 422 with
//! the reader's one-line reason. When the client goes away the fit is cancelled after the
//! iteration it is in ([`CancelFlag`]) and nothing of it is kept.

use super::api::AppState;
use super::guard::reject;
use super::reconstruction::{Reconstruction, ReconstructionMesh, Role};
use crate::commands::reconstruct::{
    fit_options, fstt_variant, params_json, variant_values, FitArgs,
};
use axum::body::{Body, Bytes};
use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use cranio::fit::{fit_multilinear, CancelFlag, FitState, ModelPart};
use cranio::registration::InitialAlignment;
use serde::Deserialize;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};

/// FSTT variants made after a fit of a skull (as `face-from-skull --variants 5`).
const VARIANTS: usize = 5;

/// The query of `POST /api/fit`.
#[derive(Debug, Deserialize)]
pub struct FitQuery {
    kind: String,
    name: String,
}

/// Holds the one-fit-at-a-time flag while a fit runs; clears it when dropped.
struct FitSlot(Arc<AtomicBool>);

impl FitSlot {
    fn take(flag: &Arc<AtomicBool>) -> Option<FitSlot> {
        flag.compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire)
            .ok()
            .map(|_| FitSlot(Arc::clone(flag)))
    }
}

impl Drop for FitSlot {
    fn drop(&mut self) {
        self.0.store(false, Ordering::Release);
    }
}

/// The lines the fit sends, as a response body stream.
struct Lines(tokio::sync::mpsc::Receiver<String>);

impl futures_core::Stream for Lines {
    type Item = Result<String, std::convert::Infallible>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        self.0.poll_recv(cx).map(|line| line.map(Ok))
    }
}

/// `value` as one line of the stream.
fn line(value: Value) -> String {
    format!("{value}\n")
}

pub async fn fit(
    State(state): State<Arc<AppState>>,
    query: Result<Query<FitQuery>, QueryRejection>,
    body: Bytes,
) -> Response {
    let Query(query) = match query {
        Ok(query) => query,
        Err(rejection) => return reject(StatusCode::BAD_REQUEST, rejection.body_text()),
    };
    let part = match query.kind.as_str() {
        "face" => ModelPart::Skin,
        "skull" => ModelPart::Skull,
        other => {
            return reject(
                StatusCode::BAD_REQUEST,
                format!("kind={other:?}: expected face or skull"),
            )
        }
    };
    let name = file_name(&query.name);
    let scan = cranio::io::Format::from_path(Path::new(&name))
        .and_then(|format| format.parse(&body, &name));
    let scan = match scan {
        Ok(scan) if !scan.positions.is_empty() => scan,
        Ok(_) => {
            return reject(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("{name}: no vertices"),
            )
        }
        Err(error) => return reject(StatusCode::UNPROCESSABLE_ENTITY, error.to_string()),
    };
    let Some(slot) = FitSlot::take(&state.fitting) else {
        return reject(
            StatusCode::TOO_MANY_REQUESTS,
            "a fit is running; try again when it has ended",
        );
    };
    let mut options = match fit_options(part, InitialAlignment::Automatic, &FitArgs::default()) {
        Ok(options) => options,
        Err(error) => return reject(StatusCode::INTERNAL_SERVER_ERROR, format!("{error:#}")),
    };
    let cancel = CancelFlag::default();
    options.cancel = Some(cancel.clone());
    let (sender, receiver) = tokio::sync::mpsc::channel::<String>(64);
    let worker = Arc::clone(&state);
    tokio::task::spawn_blocking(move || {
        let _slot = slot;
        let mut on_state = |s: &FitState| {
            let state = json!({"state": {
                "iteration": s.iteration, "rms_mm": s.rms, "energy": s.energy,
                "correspondences": s.correspondences, "is_coarse": s.is_coarse,
            }});
            // A closed channel: the client went away, the fit stops after this iteration.
            if sender.blocking_send(line(state)).is_err() {
                cancel.cancel();
            }
        };
        let model = &worker.model;
        let last = match fit_multilinear(model, &scan, &options, &mut on_state) {
            Ok(fit) if !sender.is_closed() => {
                let mut params = params_json(&fit);
                let mut meshes = vec![
                    mesh(&name, Role::Scan, scan),
                    mesh("skull.ply", Role::Skull, fit.skull.clone()),
                    mesh("skin.ply", Role::Skin, fit.skin.clone()),
                ];
                if part == ModelPart::Skull {
                    for value in variant_values(VARIANTS) {
                        if let Ok(variant) = fstt_variant(model, &fit, value) {
                            let name = crate::commands::reconstruct::variant_name(value);
                            meshes.push(mesh(&name, Role::Variant(value), variant));
                        }
                    }
                }
                params["input"] = json!({ query.kind.clone(): name });
                let mut reconstruction = Reconstruction {
                    folder: PathBuf::from(format!("(upload: {name})")),
                    meshes,
                    params: params.clone(),
                    report: None,
                };
                reconstruction.measure_distances();
                worker.set_reconstruction(reconstruction);
                json!({"done": params})
            }
            Ok(_) => return,
            Err(error) => json!({"error": format!("{name}: fit failed: {error}")}),
        };
        let _ = sender.blocking_send(line(last));
    });
    (
        [
            (header::CONTENT_TYPE, "application/x-ndjson"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        Body::from_stream(Lines(receiver)),
    )
        .into_response()
}

fn mesh(name: &str, role: Role, mesh: cranio::TriMesh) -> ReconstructionMesh {
    ReconstructionMesh::new(name, role, mesh)
}

/// The last path component of an uploaded file's name, or `scan` (never a path).
fn file_name(name: &str) -> String {
    Path::new(name)
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .filter(|n| !n.is_empty())
        .unwrap_or_else(|| "scan".to_owned())
}
