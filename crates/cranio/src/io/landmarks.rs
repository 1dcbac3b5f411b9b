//! Named landmark files (DESIGN.md "Files"): read cranio JSON, 3D Slicer markups and MeshLab
//! picked points; write cranio JSON.
//!
//! Entry points: [`read_landmarks`] (format from the file name), [`parse_landmarks`] (bytes in a
//! given [`LandmarkFormat`]), [`write_landmarks`], and [`match_landmarks`] (pairs two sets by name).
//!
//! Formats:
//! - cranio JSON: `{"landmarks":[{"name":"nasion","position":[x,y,z]},…]}`;
//! - Slicer `.mrk.json`: `markups[*].controlPoints[*]` with `label` and `position`; the markup's
//!   `coordinateSystem` is `"LPS"` (Slicer's default when absent) or `"RAS"`; LPS points are
//!   converted to RAS (x and y negated), cranio's world convention;
//! - MeshLab `.pp`: XML `<point x="…" y="…" z="…" name="…" active="1"/>`; points with
//!   `active="0"` are skipped.
//!
//! A `.json` file holding a `markups` key is read as Slicer markups. Errors are [`IoError`]s whose
//! one-line Display names the file.

use super::{IoError, IoErrorKind};
use glam::DVec3;
use serde::Deserialize;
use serde_json::Value;
use std::path::Path;

/// One named point.
#[derive(Clone, Debug, PartialEq)]
pub struct Landmark {
    pub name: String,
    pub position: DVec3,
}

/// A landmark file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LandmarkFormat {
    /// `{"landmarks":[{"name":…,"position":[x,y,z]}]}` (Slicer markups are detected inside too).
    Json,
    /// 3D Slicer markups (`.mrk.json`).
    SlicerMarkups,
    /// MeshLab picked points (`.pp`).
    MeshLabPickedPoints,
}

impl LandmarkFormat {
    /// The format named by `path`: `.mrk.json` → Slicer, `.pp` → MeshLab, `.json` → cranio JSON.
    ///
    /// # Errors
    /// [`IoErrorKind::UnknownFormat`] for any other name.
    pub fn from_path(path: &Path) -> Result<Self, IoError> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        if name.ends_with(".mrk.json") {
            Ok(Self::SlicerMarkups)
        } else if name.ends_with(".pp") {
            Ok(Self::MeshLabPickedPoints)
        } else if name.ends_with(".json") {
            Ok(Self::Json)
        } else {
            let extension = path
                .extension()
                .map(|e| e.to_string_lossy().into_owned())
                .unwrap_or_default();
            Err(IoError::new(
                path.display().to_string(),
                IoErrorKind::UnknownFormat { extension },
            ))
        }
    }
}

/// Reads a landmark file (format from its name, see [`LandmarkFormat::from_path`]).
///
/// # Errors
/// An [`IoError`] naming the file: unreadable, unknown format, malformed, no landmarks, a
/// non-finite coordinate or a repeated name.
pub fn read_landmarks(path: &Path) -> Result<Vec<Landmark>, IoError> {
    let format = LandmarkFormat::from_path(path)?;
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| IoError::new(name.clone(), IoErrorKind::Os(e)))?;
    parse_landmarks(&bytes, format, &name)
}

/// Parses landmark file bytes in `format`; `name` is used in errors.
///
/// # Errors
/// As [`read_landmarks`].
pub fn parse_landmarks(
    bytes: &[u8],
    format: LandmarkFormat,
    name: &str,
) -> Result<Vec<Landmark>, IoError> {
    let malformed = |cause: String| IoError::new(name, IoErrorKind::Malformed(cause));
    let direct = match format {
        LandmarkFormat::Json => parse_cranio_json_direct(bytes),
        _ => None,
    };
    let landmarks = match (direct, format) {
        (Some(landmarks), _) => landmarks,
        (None, LandmarkFormat::Json | LandmarkFormat::SlicerMarkups) => {
            let value: Value = serde_json::from_slice(bytes)
                .map_err(|e| malformed(format!("not valid JSON: {e}")))?;
            if value.get("markups").is_some() {
                parse_slicer(&value).map_err(malformed)?
            } else if format == LandmarkFormat::SlicerMarkups {
                return Err(malformed("no \"markups\" array".into()));
            } else {
                parse_cranio_json(&value).map_err(malformed)?
            }
        }
        (None, LandmarkFormat::MeshLabPickedPoints) => {
            let text =
                std::str::from_utf8(bytes).map_err(|_| malformed("not UTF-8 text".into()))?;
            parse_picked_points(text).map_err(malformed)?
        }
    };
    if landmarks.is_empty() {
        return Err(IoError::new(name, IoErrorKind::Empty));
    }
    let mut names = std::collections::HashSet::with_capacity(landmarks.len());
    for l in &landmarks {
        if !l.position.is_finite() {
            return Err(malformed(format!(
                "landmark {:?} has a non-finite coordinate",
                l.name
            )));
        }
        if !names.insert(l.name.as_str()) {
            return Err(malformed(format!("landmark name {:?} is repeated", l.name)));
        }
    }
    Ok(landmarks)
}

/// The error naming `path` and the first named position with a non-finite coordinate (a
/// landmark file about to be written must hold none).
pub(crate) fn check_finite<'a>(
    path: &Path,
    mut positions: impl Iterator<Item = (&'a String, DVec3)>,
) -> Result<(), IoError> {
    match positions.find(|(_, p)| !p.is_finite()) {
        Some((name, _)) => Err(IoError::new(
            path.display().to_string(),
            IoErrorKind::Malformed(format!("landmark {name:?} has a non-finite coordinate")),
        )),
        None => Ok(()),
    }
}

/// Writes landmarks as cranio JSON, atomically.
///
/// # Errors
/// An [`IoError`] naming `path` for a non-finite coordinate (nothing is written) or when the
/// file cannot be written.
pub fn write_landmarks(path: &Path, landmarks: &[Landmark]) -> Result<(), IoError> {
    check_finite(path, landmarks.iter().map(|l| (&l.name, l.position)))?;
    let list: Vec<Value> = landmarks
        .iter()
        .map(|l| {
            serde_json::json!({
                "name": l.name,
                "position": [l.position.x, l.position.y, l.position.z],
            })
        })
        .collect();
    let text = serde_json::to_string_pretty(&serde_json::json!({ "landmarks": list }))
        .expect("a serde_json::Value always serialises");
    super::write_text_atomic(path, &(text + "\n"))
}

/// The positions of the landmarks named in both sets, in the order of `a`:
/// `(names, positions in a, positions in b)`.
pub fn match_landmarks(a: &[Landmark], b: &[Landmark]) -> (Vec<String>, Vec<DVec3>, Vec<DVec3>) {
    // The first landmark of each name in `b`, as a linear search would find it.
    let mut by_name = std::collections::HashMap::with_capacity(b.len());
    for lb in b {
        by_name.entry(lb.name.as_str()).or_insert(lb.position);
    }
    let mut names = Vec::new();
    let mut in_a = Vec::new();
    let mut in_b = Vec::new();
    for la in a {
        if let Some(&position) = by_name.get(la.name.as_str()) {
            names.push(la.name.clone());
            in_a.push(la.position);
            in_b.push(position);
        }
    }
    (names, in_a, in_b)
}

fn position_of(value: &Value, what: &str) -> Result<DVec3, String> {
    let array = value
        .as_array()
        .filter(|a| a.len() == 3)
        .ok_or_else(|| format!("{what}: \"position\" is not an array of 3 numbers"))?;
    let mut p = [0.0; 3];
    for (k, v) in array.iter().enumerate() {
        p[k] = v
            .as_f64()
            .ok_or_else(|| format!("{what}: \"position\" holds a non-number"))?;
    }
    Ok(DVec3::from_array(p))
}

/// The cranio JSON layout, parsed without building a [`Value`] tree first.
#[derive(Deserialize)]
struct CranioJson {
    landmarks: Vec<CranioJsonEntry>,
    /// Whether a `markups` key is present (any value, `null` too): the file is then read as
    /// Slicer markups, by the general path.
    #[serde(default, deserialize_with = "is_present")]
    markups: bool,
}

fn is_present<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<bool, D::Error> {
    serde::de::IgnoredAny::deserialize(deserializer).map(|_| true)
}

#[derive(Deserialize)]
struct CranioJsonEntry {
    name: String,
    position: [f64; 3],
}

/// The landmarks of a well-formed cranio JSON file; `None` for anything else (Slicer markups,
/// malformed files), which the general path reads or explains.
fn parse_cranio_json_direct(bytes: &[u8]) -> Option<Vec<Landmark>> {
    let file: CranioJson = serde_json::from_slice(bytes).ok()?;
    if file.markups {
        return None;
    }
    Some(
        file.landmarks
            .into_iter()
            .map(|e| Landmark {
                name: e.name,
                position: DVec3::from_array(e.position),
            })
            .collect(),
    )
}

fn parse_cranio_json(value: &Value) -> Result<Vec<Landmark>, String> {
    let list = value
        .get("landmarks")
        .and_then(Value::as_array)
        .ok_or("no \"landmarks\" array")?;
    list.iter()
        .enumerate()
        .map(|(i, entry)| {
            let what = format!("landmark {i}");
            let name = entry
                .get("name")
                .and_then(Value::as_str)
                .ok_or_else(|| format!("{what}: no \"name\" string"))?;
            let position = position_of(
                entry
                    .get("position")
                    .ok_or_else(|| format!("{what}: no \"position\""))?,
                &what,
            )?;
            Ok(Landmark {
                name: name.to_owned(),
                position,
            })
        })
        .collect()
}

fn parse_slicer(value: &Value) -> Result<Vec<Landmark>, String> {
    let markups = value
        .get("markups")
        .and_then(Value::as_array)
        .ok_or("\"markups\" is not an array")?;
    let mut landmarks = Vec::new();
    for (m, markup) in markups.iter().enumerate() {
        let system = markup
            .get("coordinateSystem")
            .and_then(Value::as_str)
            .unwrap_or("LPS");
        let is_lps = match system.to_ascii_uppercase().as_str() {
            "LPS" => true,
            "RAS" => false,
            other => return Err(format!("markup {m}: unknown coordinateSystem {other:?}")),
        };
        let Some(points) = markup.get("controlPoints").and_then(Value::as_array) else {
            continue;
        };
        for (i, point) in points.iter().enumerate() {
            let what = format!("markup {m} control point {i}");
            let name = point
                .get("label")
                .and_then(Value::as_str)
                .ok_or_else(|| format!("{what}: no \"label\" string"))?;
            let mut position = position_of(
                point
                    .get("position")
                    .ok_or_else(|| format!("{what}: no \"position\""))?,
                &what,
            )?;
            if is_lps {
                position.x = -position.x;
                position.y = -position.y;
            }
            landmarks.push(Landmark {
                name: name.to_owned(),
                position,
            });
        }
    }
    Ok(landmarks)
}

/// The value of attribute `key` in one XML start tag's text (`x="1.5" name='a'`).
fn attribute<'a>(tag: &'a str, key: &str) -> Option<&'a str> {
    let mut rest = tag;
    while let Some(at) = rest.find(key) {
        let before_ok = at == 0 || rest.as_bytes()[at - 1].is_ascii_whitespace();
        let after = rest[at + key.len()..].trim_start();
        if before_ok {
            if let Some(after_eq) = after.strip_prefix('=') {
                let after_eq = after_eq.trim_start();
                let quote = after_eq.chars().next()?;
                if quote == '"' || quote == '\'' {
                    let body = &after_eq[1..];
                    return body.find(quote).map(|end| &body[..end]);
                }
            }
        }
        rest = &rest[at + key.len()..];
    }
    None
}

fn parse_picked_points(text: &str) -> Result<Vec<Landmark>, String> {
    let mut landmarks = Vec::new();
    let mut rest = text;
    let mut index = 0usize;
    while let Some(start) = rest.find("<point") {
        let after = &rest[start + "<point".len()..];
        let end = after
            .find('>')
            .ok_or_else(|| format!("point {index}: unterminated <point> tag"))?;
        let tag = &after[..end];
        rest = &after[end..];
        // `<pointset>` and similar longer tag names are not points.
        if !tag.starts_with(|c: char| c.is_ascii_whitespace() || c == '/') {
            continue;
        }
        let what = format!("point {index}");
        index += 1;
        if attribute(tag, "active").is_some_and(|a| a.trim() == "0") {
            continue;
        }
        let mut p = [0.0; 3];
        for (k, key) in ["x", "y", "z"].iter().enumerate() {
            let raw = attribute(tag, key).ok_or_else(|| format!("{what}: no {key}= attribute"))?;
            p[k] = raw
                .trim()
                .parse::<f64>()
                .map_err(|_| format!("{what}: {key}={raw:?} is not a number"))?;
        }
        let name = attribute(tag, "name").ok_or_else(|| format!("{what}: no name= attribute"))?;
        landmarks.push(Landmark {
            name: name.to_owned(),
            position: DVec3::from_array(p),
        });
    }
    Ok(landmarks)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cranio_json_round_trip() {
        let landmarks = vec![
            Landmark {
                name: "nasion".into(),
                position: DVec3::new(1.5, -2.0, 3.25),
            },
            Landmark {
                name: "gnathion".into(),
                position: DVec3::new(0.0, -90.0, 10.0),
            },
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.json");
        write_landmarks(&path, &landmarks).unwrap();
        assert_eq!(read_landmarks(&path).unwrap(), landmarks);
    }

    #[test]
    fn slicer_lps_is_converted_to_ras() {
        let text = r#"{"markups":[{"type":"Fiducial","coordinateSystem":"LPS",
            "controlPoints":[{"label":"nasion","position":[1.0,2.0,3.0]}]},
            {"coordinateSystem":"RAS","controlPoints":[{"label":"pogonion","position":[4,5,6]}]}]}"#;
        let l =
            parse_landmarks(text.as_bytes(), LandmarkFormat::SlicerMarkups, "a.mrk.json").unwrap();
        assert_eq!(l[0].position, DVec3::new(-1.0, -2.0, 3.0));
        assert_eq!(l[1].position, DVec3::new(4.0, 5.0, 6.0));
        // The same text under a plain .json name is detected as Slicer markups.
        let l2 = parse_landmarks(text.as_bytes(), LandmarkFormat::Json, "a.json").unwrap();
        assert_eq!(l, l2);
    }

    #[test]
    fn meshlab_picked_points() {
        let text = r#"<!DOCTYPE PickedPoints><PickedPoints><DocumentData></DocumentData>
            <point x="1" y="2.5" z="-3" active="1" name="nasion"/>
            <point active="0" x="9" y="9" z="9" name="ignored"/>
            <point name='left ear' x=" 4e1" y="0" z="0"/></PickedPoints>"#;
        let l =
            parse_landmarks(text.as_bytes(), LandmarkFormat::MeshLabPickedPoints, "a.pp").unwrap();
        assert_eq!(l.len(), 2);
        assert_eq!(l[0].name, "nasion");
        assert_eq!(l[0].position, DVec3::new(1.0, 2.5, -3.0));
        assert_eq!(l[1].name, "left ear");
        assert_eq!(l[1].position.x, 40.0);
    }

    #[test]
    fn errors_name_the_file_in_one_line() {
        let cases: [(&str, LandmarkFormat); 5] = [
            ("{", LandmarkFormat::Json),
            (
                r#"{"landmarks":[{"name":"a","position":[1,2]}]}"#,
                LandmarkFormat::Json,
            ),
            (r#"{"landmarks":[]}"#, LandmarkFormat::Json),
            (
                r#"{"landmarks":[{"name":"a","position":[1,2,3]},{"name":"a","position":[1,2,3]}]}"#,
                LandmarkFormat::Json,
            ),
            (
                r#"<point x="a" y="1" z="2" name="n"/>"#,
                LandmarkFormat::MeshLabPickedPoints,
            ),
        ];
        for (text, format) in cases {
            let error = parse_landmarks(text.as_bytes(), format, "bad.file").unwrap_err();
            let shown = error.to_string();
            assert!(shown.starts_with("bad.file: "), "{shown}");
            assert!(!shown.contains('\n'), "{shown}");
        }
        assert!(LandmarkFormat::from_path(Path::new("x.txt")).is_err());
    }

    /// A million landmarks parse (with the repeated-name check) and match by name in linear
    /// time; the quadratic search took hours for this many.
    #[test]
    fn a_million_landmarks_parse_and_match_quickly() {
        let n = 1_000_000;
        let mut text = String::from("{\"landmarks\":[");
        for i in 0..n {
            let comma = if i + 1 < n { "," } else { "" };
            text += &format!("{{\"name\":\"p{i}\",\"position\":[{i},0,1]}}{comma}");
        }
        text += "]}";
        let start = std::time::Instant::now();
        let a = parse_landmarks(text.as_bytes(), LandmarkFormat::Json, "big.json").unwrap();
        let mut b = a.clone();
        b.reverse();
        let (names, in_a, in_b) = match_landmarks(&a, &b);
        let elapsed = start.elapsed();
        assert_eq!(names.len(), n);
        assert_eq!(in_a, in_b);
        assert!(elapsed.as_secs_f64() < 20.0, "{elapsed:?}");
    }

    /// The direct parse of cranio JSON gives what the general path gives, and leaves files
    /// with a `markups` key (even `null`) and malformed ones to the general path.
    #[test]
    fn the_direct_cranio_json_parse_agrees_with_the_general_path() {
        let text = br#"{"extra":1,"landmarks":[{"name":"a","position":[1,2.5,-3e2],"x":0},
            {"name":"b","position":[0,0,0]}]}"#;
        let direct = parse_cranio_json_direct(text).unwrap();
        let general = parse_cranio_json(&serde_json::from_slice(text).unwrap()).unwrap();
        assert_eq!(direct, general);
        let with_markups = br#"{"markups":null,"landmarks":[{"name":"a","position":[1,2,3]}]}"#;
        assert!(parse_cranio_json_direct(with_markups).is_none());
        assert!(parse_landmarks(with_markups, LandmarkFormat::Json, "m.json").is_err());
        assert!(parse_cranio_json_direct(br#"{"landmarks":[{"name":"a"}]}"#).is_none());
    }

    #[test]
    fn writing_a_non_finite_landmark_fails_and_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.json");
        let bad = [Landmark {
            name: "nasion".into(),
            position: DVec3::new(1.0, f64::NAN, 0.0),
        }];
        let error = write_landmarks(&path, &bad).unwrap_err();
        assert_eq!(
            error.to_string(),
            format!(
                "{}: landmark \"nasion\" has a non-finite coordinate",
                path.display()
            )
        );
        assert!(!path.exists());
    }

    #[test]
    fn matching_by_name_keeps_the_first_sets_order() {
        let make = |names: &[&str]| -> Vec<Landmark> {
            names
                .iter()
                .enumerate()
                .map(|(i, n)| Landmark {
                    name: (*n).into(),
                    position: DVec3::splat(i as f64),
                })
                .collect()
        };
        let (names, a, b) = match_landmarks(&make(&["a", "b", "c"]), &make(&["c", "x", "a"]));
        assert_eq!(names, ["a", "c"]);
        assert_eq!(a, [DVec3::splat(0.0), DVec3::splat(2.0)]);
        assert_eq!(b, [DVec3::splat(2.0), DVec3::splat(0.0)]);
    }
}
