//! Cephalometric landmark files: `cephalometry.json` (and the template's landmark file, the
//! same layout) and 3D Slicer markups of the landmarks' positions.
//!
//! Layout (issue #33): `{"landmarks": [{"name": "Nasion", "surface": "skull", "triangle": 1234,
//! "barycentric": [b0, b1, b2], "position": [x, y, z], "sigma_mm": null}, …], "measurements":
//! […], "skeletal_class": "I"}`; a combined landmark (Sella) has `"triangle": null`,
//! `"barycentric": null` and `"combination": {"Sella floor": 0.5, …}`.
//!
//! Reading ([`read_cephalometric_landmarks`]) is lenient so that a user can edit the file: an
//! entry needs a `name` and either `triangle` + `barycentric`, a `combination`, or only a
//! `position` (then [`crate::cephalometry::LandmarkSet::from_entries`] snaps it to the
//! template). The project's landmark JSON and Slicer `.mrk.json` files are read as
//! position-only entries ([`super::landmarks`]). Other keys (`measurements`, …) are ignored.

use super::landmarks::{check_finite, parse_landmarks, LandmarkFormat};
use super::{IoError, IoErrorKind};
use crate::cephalometry::{Located, Location, Surface, SurfacePoint};
use glam::DVec3;
use serde_json::{json, Value};
use std::path::Path;

/// One entry of a landmark file as read.
#[derive(Clone, Debug, PartialEq)]
pub struct LandmarkEntry {
    pub name: String,
    /// `None`: decided from the name (the soft-tissue names lie on the skin).
    pub surface: Option<Surface>,
    /// `None`: a position-only entry, to be snapped to the template.
    pub location: Option<Location>,
    pub position: Option<DVec3>,
}

/// Reads a landmark file (module docs): `.mrk.json` as Slicer markups, other `.json` files as
/// cranio cephalometry JSON or the project's landmark JSON.
///
/// # Errors
/// An [`IoError`] naming the file: unreadable, not JSON, an entry without a name, a malformed
/// triangle / barycentric / combination / position, an unknown surface, no landmarks.
pub fn read_cephalometric_landmarks(path: &Path) -> Result<Vec<LandmarkEntry>, IoError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| IoError::new(name.clone(), e))?;
    let format = LandmarkFormat::from_path(path)?;
    let malformed = |cause: String| IoError::new(name.clone(), IoErrorKind::Malformed(cause));
    if format != LandmarkFormat::Json {
        return Ok(position_entries(parse_landmarks(&bytes, format, &name)?));
    }
    let value: Value =
        serde_json::from_slice(&bytes).map_err(|e| malformed(format!("not valid JSON: {e}")))?;
    if value.get("markups").is_some() {
        return Ok(position_entries(parse_landmarks(&bytes, format, &name)?));
    }
    let list = value
        .get("landmarks")
        .and_then(Value::as_array)
        .ok_or_else(|| malformed("no \"landmarks\" array".into()))?;
    if list.is_empty() {
        return Err(IoError::new(name, IoErrorKind::Empty));
    }
    let entries = list
        .iter()
        .enumerate()
        .map(|(i, entry)| parse_entry(entry).map_err(|e| malformed(format!("landmark {i}: {e}"))))
        .collect::<Result<Vec<_>, _>>()?;
    let mut seen = std::collections::HashSet::new();
    for e in &entries {
        if !seen.insert(e.name.as_str()) {
            return Err(malformed(format!("landmark name {:?} is repeated", e.name)));
        }
    }
    Ok(entries)
}

fn position_entries(landmarks: Vec<super::landmarks::Landmark>) -> Vec<LandmarkEntry> {
    landmarks
        .into_iter()
        .map(|l| LandmarkEntry {
            name: l.name,
            surface: None,
            location: None,
            position: Some(l.position),
        })
        .collect()
}

fn numbers<const N: usize>(value: &Value, key: &str) -> Result<Option<[f64; N]>, String> {
    match value.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => {
            let array = v
                .as_array()
                .filter(|a| a.len() == N)
                .ok_or_else(|| format!("\"{key}\" is not an array of {N} numbers"))?;
            let mut out = [0.0; N];
            for (k, x) in array.iter().enumerate() {
                out[k] = x
                    .as_f64()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| format!("\"{key}\" holds a non-number"))?;
            }
            Ok(Some(out))
        }
    }
}

fn parse_entry(entry: &Value) -> Result<LandmarkEntry, String> {
    let name = entry
        .get("name")
        .and_then(Value::as_str)
        .ok_or("no \"name\" string")?
        .to_owned();
    let surface = match entry.get("surface") {
        None | Some(Value::Null) => None,
        Some(v) => Some(
            v.as_str()
                .and_then(Surface::from_name)
                .ok_or_else(|| format!("{name}: \"surface\" is not \"skull\" or \"skin\""))?,
        ),
    };
    let position = numbers::<3>(entry, "position")
        .map_err(|e| format!("{name}: {e}"))?
        .map(DVec3::from_array);
    let barycentric = numbers::<3>(entry, "barycentric").map_err(|e| format!("{name}: {e}"))?;
    let triangle = match entry.get("triangle") {
        None | Some(Value::Null) => None,
        Some(v) => Some(
            v.as_u64()
                .filter(|&t| t <= u32::MAX as u64)
                .ok_or_else(|| format!("{name}: \"triangle\" is not a triangle index"))?
                as u32,
        ),
    };
    let location = match (triangle, barycentric, entry.get("combination")) {
        (Some(triangle), Some(barycentric), _) => {
            let sum: f64 = barycentric.iter().sum();
            if (sum - 1.0).abs() > 1e-6 || barycentric.iter().any(|&b| b < -1e-6) {
                return Err(format!(
                    "{name}: \"barycentric\" must be non-negative and sum to 1"
                ));
            }
            Some(Location::Surface(SurfacePoint {
                triangle,
                barycentric,
                position: position.unwrap_or(DVec3::NAN),
            }))
        }
        (Some(_), None, _) | (None, Some(_), _) => {
            return Err(format!(
                "{name}: \"triangle\" and \"barycentric\" go together"
            ))
        }
        (None, None, Some(combination)) if !combination.is_null() => {
            let parts = combination
                .as_object()
                .ok_or_else(|| format!("{name}: \"combination\" is not an object"))?;
            let parts = parts
                .iter()
                .map(|(k, v)| {
                    v.as_f64()
                        .filter(|w| w.is_finite())
                        .map(|w| (k.clone(), w))
                        .ok_or_else(|| {
                            format!("{name}: combination weight of {k:?} is not a number")
                        })
                })
                .collect::<Result<Vec<_>, _>>()?;
            let sum: f64 = parts.iter().map(|(_, w)| w).sum();
            if parts.is_empty() || (sum - 1.0).abs() > 1e-6 {
                return Err(format!("{name}: combination weights must sum to 1"));
            }
            Some(Location::Combination(parts))
        }
        _ => None,
    };
    if location.is_none() && position.is_none() {
        return Err(format!(
            "{name}: needs \"triangle\" + \"barycentric\", \"combination\" or \"position\""
        ));
    }
    Ok(LandmarkEntry {
        name,
        surface,
        location,
        position,
    })
}

/// The JSON of one landmark (module docs) at `position`; `sigma_mm` is `null` (no posterior
/// samples yet).
pub fn landmark_json(name: &str, surface: Surface, location: &Location, position: DVec3) -> Value {
    let mut value = json!({
        "name": name,
        "surface": surface.name(),
        "triangle": null,
        "barycentric": null,
        "position": [position.x, position.y, position.z],
        "sigma_mm": null,
    });
    match location {
        Location::Surface(p) => {
            value["triangle"] = json!(p.triangle);
            value["barycentric"] = json!(p.barycentric);
        }
        Location::Combination(parts) => {
            let map: serde_json::Map<String, Value> =
                parts.iter().map(|(k, w)| (k.clone(), json!(w))).collect();
            value["combination"] = Value::Object(map);
        }
    }
    value
}

/// Writes the positions as 3D Slicer markups (one fiducial list, RAS, as cranio's frame is),
/// atomically.
///
/// # Errors
/// An [`IoError`] naming `path` for a non-finite position (nothing is written) or a failed write.
pub fn write_slicer_markups(path: &Path, landmarks: &[Located]) -> Result<(), IoError> {
    check_finite(path, landmarks.iter().map(|l| (&l.name, l.position)))?;
    let points: Vec<Value> = landmarks
        .iter()
        .map(|l| {
            json!({
                "label": l.name,
                "position": [l.position.x, l.position.y, l.position.z],
                "description": l.surface.name(),
            })
        })
        .collect();
    let doc = json!({
        "@schema": "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/markups-schema-v1.0.3.json#",
        "markups": [{"type": "Fiducial", "coordinateSystem": "RAS", "controlPoints": points}],
    });
    let text = serde_json::to_string_pretty(&doc).expect("a serde_json::Value always serialises");
    super::write_text_atomic(path, &(text + "\n"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_of_every_kind_and_errors_in_one_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.json");
        let text = r#"{"landmarks":[
            {"name":"Nasion","surface":"skull","triangle":3,"barycentric":[0.2,0.3,0.5],"position":[1,2,3]},
            {"name":"Sella","triangle":null,"barycentric":null,"combination":{"a":0.5,"b":0.5}},
            {"name":"Pronasale","position":[0,1,2]}],"measurements":[]}"#;
        std::fs::write(&path, text).unwrap();
        let entries = read_cephalometric_landmarks(&path).unwrap();
        assert_eq!(entries.len(), 3);
        assert!(matches!(
            entries[0].location,
            Some(Location::Surface(SurfacePoint { triangle: 3, .. }))
        ));
        assert!(matches!(
            entries[1].location,
            Some(Location::Combination(_))
        ));
        assert_eq!(entries[2].location, None);
        assert_eq!(entries[2].position, Some(DVec3::new(0.0, 1.0, 2.0)));
        for bad in [
            r#"{"landmarks":[{"name":"N","triangle":3}]}"#,
            r#"{"landmarks":[{"name":"N","triangle":3,"barycentric":[0.5,0.5,0.5]}]}"#,
            r#"{"landmarks":[{"name":"N"}]}"#,
            r#"{"landmarks":[{"name":"N","surface":"bone","position":[0,0,0]}]}"#,
            r#"{"landmarks":[{"name":"N","combination":{"a":0.3}}]}"#,
            r#"{"landmarks":[]}"#,
            "not json",
        ] {
            std::fs::write(&path, bad).unwrap();
            let error = read_cephalometric_landmarks(&path).unwrap_err().to_string();
            assert!(error.starts_with(&path.display().to_string()), "{error}");
            assert!(!error.contains('\n'), "{error}");
        }
    }

    #[test]
    fn slicer_markups_round_trip_through_the_landmark_reader() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.mrk.json");
        let landmarks = [Located {
            name: "Nasion".into(),
            surface: Surface::Skull,
            position: DVec3::new(1.0, -2.0, 3.5),
        }];
        write_slicer_markups(&path, &landmarks).unwrap();
        let entries = read_cephalometric_landmarks(&path).unwrap();
        assert_eq!(entries[0].name, "Nasion");
        assert_eq!(entries[0].position, Some(DVec3::new(1.0, -2.0, 3.5)));
    }
}
