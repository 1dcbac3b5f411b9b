//! `POST /api/reconstruction/weight` with `{"sigma": D}`: the weight change of §6.3 on the
//! reconstruction's face scan — the fit's FSTT weights moved by `D` σ along FSTT coordinate 1
//! (`w̃ = w + D·(w(e₁) − w(0))`, the direction `cranio weight` uses; `D = 0` is the fit), the
//! scan moved by the model's skin displacement
//! ([`cranio::fit::transfer_weight_change`]) and the estimated skin at the new weights. The
//! skull is not part of it: a weight change keeps the bone.
//!
//! The answer is f32 little-endian: the moved scan's positions (`3 · #V_scan`), then the skin's
//! (`3 · n_skin`), both in the scan's frame. A reconstruction without a face scan or without a
//! multilinear fit in its `params.json` is a 422.

use super::api::{binary, parse_body, weight_step, AppState, MAX_SIGMA};
use super::evaluator::Mode;
use super::guard::reject;
use super::reconstruction::{Reconstruction, Role};
use axum::body::Bytes;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::Response;
use cranio::procrustes::Similarity;
use serde::Deserialize;
use std::sync::Arc;

/// The body of `POST /api/reconstruction/weight`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WeightRequest {
    sigma: f64,
}

/// What a weight change of a reconstruction needs from its `params.json`.
struct FitWeights {
    w_skull: Vec<f64>,
    w_fstt: Vec<f64>,
    scan_from_model: Similarity,
}

/// The fit's weights and pose, if the reconstruction's input is a face scan it has and its
/// `params.json` holds a multilinear fit; else the one-line reason.
fn fit_weights(reconstruction: &Reconstruction) -> Result<FitWeights, String> {
    let params = &reconstruction.params;
    if reconstruction.input_kind() != Some("face") || !has_scan(reconstruction) {
        return Err("the reconstruction has no face scan to change the weight of".into());
    }
    let numbers = |key: &str| -> Result<Vec<f64>, String> {
        serde_json::from_value(params[key].clone())
            .map_err(|_| format!("params.json: no multilinear {key}"))
    };
    let scan_from_model = serde_json::from_value(params["scan_from_model"].clone())
        .map_err(|e| format!("params.json: scan_from_model: {e}"))?;
    Ok(FitWeights {
        w_skull: numbers("w_skull")?,
        w_fstt: numbers("w_fstt")?,
        scan_from_model,
    })
}

fn has_scan(reconstruction: &Reconstruction) -> bool {
    reconstruction.meshes.iter().any(|m| m.role == Role::Scan)
}

/// Whether [`weight_change`] can change the weight of `reconstruction` (for the page).
pub fn is_available(reconstruction: &Reconstruction) -> bool {
    fit_weights(reconstruction).is_ok()
}

pub async fn weight_change(State(state): State<Arc<AppState>>, body: Bytes) -> Response {
    let request: WeightRequest = match parse_body(&body, r#"{"sigma":D}"#) {
        Ok(request) => request,
        Err(response) => return response,
    };
    if !request.sigma.is_finite() || request.sigma.abs() > MAX_SIGMA {
        return reject(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "sigma = {}: not a number within ±{MAX_SIGMA} σ",
                request.sigma
            ),
        );
    }
    let Some(reconstruction) = state.reconstruction() else {
        return reject(StatusCode::NOT_FOUND, "no reconstruction is shown");
    };
    let ml = &state.model.multilinear;
    let weights = fit_weights(&reconstruction).and_then(|fit| {
        if fit.w_skull.len() != ml.r_skull || fit.w_fstt.len() != ml.r_fstt {
            return Err("params.json: the fit's weights do not match the model's modes".into());
        }
        let step = weight_step(&state, Mode::Fstt, 0)?;
        let w_new = (fit.w_fstt.iter().zip(&step))
            .map(|(w, d)| w + request.sigma * d)
            .collect::<Vec<f64>>();
        Ok((fit, w_new))
    });
    let (fit, w_new) = match weights {
        Ok(weights) => weights,
        Err(reason) => return reject(StatusCode::UNPROCESSABLE_ENTITY, reason),
    };
    let worker = Arc::clone(&state);
    let moved = tokio::task::spawn_blocking(move || {
        let model = &worker.model;
        let scan = reconstruction
            .meshes
            .iter()
            .find(|m| m.role == Role::Scan)
            .map(|m| &m.mesh)?;
        let moved = cranio::fit::transfer_weight_change(
            model,
            &fit.w_skull,
            &fit.w_fstt,
            &w_new,
            &fit.scan_from_model,
            scan,
        )
        .ok()?;
        let x = model.multilinear.evaluate(&fit.w_skull, &w_new);
        let skin = x[..3 * model.multilinear.n_skin].chunks_exact(3).map(|p| {
            let p = cranio::DVec3::new(p[0].into(), p[1].into(), p[2].into());
            fit.scan_from_model.apply(p)
        });
        let values: Vec<f32> = moved
            .positions
            .iter()
            .copied()
            .chain(skin)
            .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        Some(values)
    })
    .await;
    match moved {
        Ok(Some(values)) => binary(values.into_iter().flat_map(f32::to_le_bytes).collect()),
        _ => reject(
            StatusCode::UNPROCESSABLE_ENTITY,
            "the weight change failed (the scan or the model's skin)",
        ),
    }
}
