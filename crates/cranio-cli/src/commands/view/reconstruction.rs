//! A reconstruction folder (from `skull-from-face` / `face-from-skull`) for the viewer: the
//! estimated skull and skin, the FSTT variants `skin_fstt_<±x.xx>.ply`, the input scan (the file
//! `params.json` names under `input`, or `--scan`), the fit's figures from `params.json` and, when
//! present, the RMS figures of a `cranio compare` report (`report.json`) in the same folder.
//!
//! Per-vertex values for the page's colours: the distance of each vertex of the estimate of the
//! scan's kind (skin and variants for a face scan, skull for a skull scan) to the scan's surface
//! ([`Reconstruction::measure_distances`], closest points on a BVH), and the posterior σ that
//! `--uncertainty` writes as the PLY vertex property `sigma_mm`.

use anyhow::{bail, Context, Result};
use cranio::spatial::Bvh;
use cranio::TriMesh;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// The value shown red (and above) by the page's distance and σ colours (blue at 0), mm; the
/// scale of the σ colours in the PLYs the uncertainty outputs write.
pub const COLOR_MAX_MM: f64 = 3.0;

/// What a mesh of a reconstruction is.
#[derive(Clone, Debug, PartialEq)]
pub enum Role {
    /// The scan the model was fitted to.
    Scan,
    /// The estimated (or fitted) skull.
    Skull,
    /// The estimated skin at the fitted FSTT.
    Skin,
    /// The skin at FSTT coordinate 1 = the value, σ.
    Variant(f64),
}

/// One mesh of a reconstruction.
#[derive(Clone, Debug)]
pub struct ReconstructionMesh {
    pub name: String,
    pub role: Role,
    pub mesh: TriMesh,
    /// `#V` distances to the scan's surface, mm (scan frame), for an estimate of the scan's kind.
    pub distance_mm: Option<Vec<f64>>,
    /// `#V` posterior σ, mm, when the file has the `sigma_mm` property.
    pub sigma_mm: Option<Vec<f64>>,
}

impl ReconstructionMesh {
    /// A mesh without per-vertex values.
    pub fn new(name: &str, role: Role, mesh: TriMesh) -> Self {
        ReconstructionMesh {
            name: name.to_owned(),
            role,
            mesh,
            distance_mm: None,
            sigma_mm: None,
        }
    }

    /// `folder/name`, with its `sigma_mm` values if it has them.
    fn read(folder: &Path, name: &str, role: Role) -> Result<Self> {
        let (mesh, sigma_mm) =
            cranio::io::read_mesh_with_vertex_scalar(&folder.join(name), "sigma_mm")?;
        Ok(ReconstructionMesh {
            sigma_mm,
            ..ReconstructionMesh::new(name, role, mesh)
        })
    }
}

/// A loaded reconstruction folder.
#[derive(Clone, Debug)]
pub struct Reconstruction {
    pub folder: PathBuf,
    pub meshes: Vec<ReconstructionMesh>,
    /// `params.json` as written by the fit.
    pub params: Value,
    /// `report.json` of `cranio compare`, if the folder has one.
    pub report: Option<Value>,
}

/// `skin_fstt_<±x.xx>.ply` → the value.
fn variant_value(name: &str) -> Option<f64> {
    name.strip_prefix("skin_fstt_")?
        .strip_suffix(".ply")?
        .parse()
        .ok()
        .filter(|v: &f64| v.is_finite())
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))
}

impl Reconstruction {
    /// Reads `folder`; `scan` overrides the input scan that `params.json` names (a missing input
    /// scan is a warning: the reconstruction is shown without it).
    ///
    /// # Errors
    /// If `params.json`, `skull.ply` or `skin.ply` is missing or malformed, a listed variant
    /// cannot be read, or the scan (given, or named by `params.json` and present) cannot be
    /// read.
    pub fn load(folder: &Path, scan: Option<&Path>) -> Result<Self> {
        if !folder.is_dir() {
            bail!("{}: not a folder", folder.display());
        }
        let params = read_json(&folder.join("params.json"))?;
        let report_path = folder.join("report.json");
        let report = report_path
            .exists()
            .then(|| read_json(&report_path))
            .transpose()?;
        let mut meshes = Vec::new();
        let input = params["input"]
            .as_object()
            .and_then(|o| o.values().next())
            .and_then(Value::as_str)
            .map(PathBuf::from);
        match (scan, input) {
            (Some(scan), _) => meshes.push(ReconstructionMesh::new(
                &file_name(scan),
                Role::Scan,
                cranio::io::read_mesh(scan)?,
            )),
            (None, Some(input)) if input.exists() => meshes.push(ReconstructionMesh::new(
                &file_name(&input),
                Role::Scan,
                cranio::io::read_mesh(&input)?,
            )),
            (None, Some(input)) => eprintln!(
                "warning: {}: the input scan is absent; showing the reconstruction without it \
                 (--scan names it)",
                input.display()
            ),
            (None, None) => {}
        }
        for (name, role) in [("skull.ply", Role::Skull), ("skin.ply", Role::Skin)] {
            meshes.push(ReconstructionMesh::read(folder, name, role)?);
        }
        let variants = params["variants"].as_array().cloned().unwrap_or_default();
        for name in variants.iter().filter_map(Value::as_str) {
            let value = variant_value(name).with_context(|| {
                format!(
                    "{}: variant {name:?} is not skin_fstt_<value>.ply",
                    folder.display()
                )
            })?;
            meshes.push(ReconstructionMesh::read(
                folder,
                name,
                Role::Variant(value),
            )?);
        }
        let mut reconstruction = Reconstruction {
            folder: folder.to_path_buf(),
            meshes,
            params,
            report,
        };
        reconstruction.measure_distances();
        Ok(reconstruction)
    }

    /// Sets `distance_mm` of every estimate of the scan's kind (`params.json`'s `input` key:
    /// `face` → skin and variants, `skull` → skull) to its vertices' distances to the scan's
    /// surface. Without a scan with triangles, nothing is measured.
    pub fn measure_distances(&mut self) {
        let kind = self.input_kind().map(str::to_owned);
        let Some(scan) = self
            .meshes
            .iter()
            .find(|m| m.role == Role::Scan && !m.mesh.faces.is_empty())
        else {
            return;
        };
        let bvh = Bvh::new(&scan.mesh);
        let is_measured = |role: &Role| match kind.as_deref() {
            Some("face") => matches!(role, Role::Skin | Role::Variant(_)),
            Some("skull") => *role == Role::Skull,
            _ => false,
        };
        let distances: Vec<Option<Vec<f64>>> = self
            .meshes
            .iter()
            .map(|m| {
                is_measured(&m.role).then(|| {
                    bvh.closest_points(&m.mesh.positions, None)
                        .into_iter()
                        .map(|hit| hit.map_or(f64::NAN, |h| h.distance))
                        .collect()
                })
            })
            .collect();
        for (mesh, distance) in self.meshes.iter_mut().zip(distances) {
            mesh.distance_mm = distance;
        }
    }

    /// `params.json`'s `input` kind: `face` or `skull`.
    pub fn input_kind(&self) -> Option<&str> {
        self.params["input"]
            .as_object()
            .and_then(|o| o.keys().next())
            .map(String::as_str)
    }

    /// The description the page reads (`GET /api/reconstruction`).
    pub fn summary(&self) -> Value {
        let meshes: Vec<Value> = self
            .meshes
            .iter()
            .map(|m| {
                let (role, value) = match m.role {
                    Role::Scan => ("scan", None),
                    Role::Skull => ("skull", None),
                    Role::Skin => ("skin", None),
                    Role::Variant(v) => ("variant", Some(v)),
                };
                json!({
                    "name": m.name,
                    "role": role,
                    "value": value,
                    "vertices": m.mesh.positions.len(),
                    "faces": m.mesh.faces.len(),
                    "has_distance": m.distance_mm.is_some(),
                    "has_sigma": m.sigma_mm.is_some(),
                })
            })
            .collect();
        let param = |key: &str| self.params.get(key).cloned().unwrap_or(Value::Null);
        let report = self.report.as_ref().map(|r| {
            json!({
                "rms_mm": r.get("rms_mm"), "mean_mm": r.get("mean_mm"),
                "p95_mm": r.get("p95_mm"), "max_mm": r.get("max_mm"),
                "reference": r.get("reference"),
            })
        });
        json!({
            "folder": self.folder.display().to_string(),
            "model": param("model"),
            "rms_mm": param("rms_mm"),
            "iterations": param("iterations"),
            "c_skull": param("c_skull"),
            "c_fstt": param("c_fstt"),
            "report": report,
            "meshes": meshes,
            "distance_color_max_mm": COLOR_MAX_MM,
            "sigma_color_max_mm": COLOR_MAX_MM,
        })
    }
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variant_names_give_their_values() {
        assert_eq!(variant_value("skin_fstt_+1.00.ply"), Some(1.0));
        assert_eq!(variant_value("skin_fstt_-2.00.ply"), Some(-2.0));
        assert_eq!(variant_value("skin_fstt_nan.ply"), None);
        assert_eq!(variant_value("skin.ply"), None);
    }
}
