//! The measurements of a lateral cephalogram, on the landmarks' positions.
//!
//! - Midsagittal plane: the least-squares plane (normal = the covariance's eigenvector of the
//!   smallest eigenvalue) through the midline landmarks (Sella, Nasion, ANS, PNS, A-point,
//!   B-point, Pogonion, Gnathion, Menton) and the midpoints of the bilateral pairs present on
//!   both sides (Orbitale, Porion, Gonion, Condylion, Articulare). Every landmark is projected
//!   onto it, a bilateral one as the mean of its two sides, as a cephalogram projects them.
//! - Angles (degrees) between projected points: SNA = ∠S-N-A, SNB = ∠S-N-B, ANB = SNA − SNB;
//!   the mandibular plane angle MP-SN between the lines S→N and Go→Me.
//! - Skeletal class by ANB: I for 0–4°, II above 4°, III below 0°.
//! - Lengths (mm) between projected points: N-Me, N-ANS, ANS-Me, S-Go; the ratio ANS-Me / N-Me.
//!
//! Angles and the ratio do not change under a rigid motion or a scale of the positions;
//! lengths are multiplied by `mm_per_unit`, so an input in metres gives lengths in mm.
//! σ of every measurement is `None` until posterior samples exist (module docs of [`super`]).

use super::{names, Located};
use crate::registration::align::symmetric_eigen;
use glam::DVec3;

/// One measurement; `value` is `None` when a landmark it needs is missing.
#[derive(Clone, Debug, PartialEq)]
pub struct Measurement {
    pub name: &'static str,
    pub value: Option<f64>,
    /// Standard deviation from posterior samples; `None` until they exist.
    pub sigma: Option<f64>,
    /// `"deg"`, `"mm"` or `"ratio"`.
    pub units: &'static str,
}

/// Skeletal class by ANB (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SkeletalClass {
    I,
    II,
    III,
}

impl SkeletalClass {
    pub fn from_anb(anb_degrees: f64) -> Self {
        if anb_degrees > 4.0 {
            SkeletalClass::II
        } else if anb_degrees < 0.0 {
            SkeletalClass::III
        } else {
            SkeletalClass::I
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            SkeletalClass::I => "I",
            SkeletalClass::II => "II",
            SkeletalClass::III => "III",
        }
    }
}

/// All measurements of one landmark set.
#[derive(Clone, Debug, PartialEq)]
pub struct Measurements {
    pub items: Vec<Measurement>,
    pub skeletal_class: Option<SkeletalClass>,
    /// The midsagittal plane `(point, unit normal)`, when at least three landmarks span it.
    pub plane: Option<(DVec3, DVec3)>,
    /// The projected landmark positions used (a bilateral pair under its name without the side).
    pub projected: Vec<(String, DVec3)>,
}

impl Measurements {
    pub fn value(&self, name: &str) -> Option<f64> {
        self.items.iter().find(|m| m.name == name)?.value
    }
}

const MIDLINE: [&str; 9] = [
    names::SELLA,
    names::NASION,
    names::ANS,
    names::PNS,
    names::A_POINT,
    names::B_POINT,
    names::POGONION,
    names::GNATHION,
    names::MENTON,
];

const BILATERAL: [(&str, [&str; 2]); 5] = [
    ("Orbitale", names::ORBITALE),
    ("Porion", names::PORION),
    ("Gonion", names::GONION),
    ("Condylion", names::CONDYLION),
    ("Articulare", names::ARTICULARE),
];

/// The measurements of the module docs from landmark positions in any frame whose length unit
/// is `mm_per_unit` mm.
pub fn measure(landmarks: &[Located], mm_per_unit: f64) -> Measurements {
    let get = |name: &str| {
        landmarks
            .iter()
            .find(|l| l.name == name)
            .map(|l| l.position)
    };
    let mut points: Vec<(String, DVec3)> = Vec::new();
    let mut plane_points: Vec<DVec3> = Vec::new();
    for name in MIDLINE {
        if let Some(p) = get(name) {
            points.push((name.to_owned(), p));
            plane_points.push(p);
        }
    }
    for (name, [left, right]) in BILATERAL {
        match (get(left), get(right)) {
            (Some(l), Some(r)) => {
                points.push((name.to_owned(), 0.5 * (l + r)));
                plane_points.push(0.5 * (l + r));
            }
            (Some(p), None) | (None, Some(p)) => points.push((name.to_owned(), p)),
            (None, None) => {}
        }
    }
    let plane = fit_plane(&plane_points);
    let projected: Vec<(String, DVec3)> = match plane {
        Some((c, n)) => points
            .into_iter()
            .map(|(name, p)| (name, p - (p - c).dot(n) * n))
            .collect(),
        None => Vec::new(),
    };
    let at = |name: &str| projected.iter().find(|(n, _)| n == name).map(|(_, p)| *p);
    let angle = |vertex: &str, a: &str, b: &str| -> Option<f64> {
        let (v, a, b) = (at(vertex)?, at(a)?, at(b)?);
        angle_degrees(a - v, b - v)
    };
    let distance = |a: &str, b: &str| Some(at(a)?.distance(at(b)?) * mm_per_unit);
    let sna = angle(names::NASION, names::SELLA, names::A_POINT);
    let snb = angle(names::NASION, names::SELLA, names::B_POINT);
    let anb = sna.zip(snb).map(|(a, b)| a - b);
    let mp = (|| {
        let sn = at(names::NASION)? - at(names::SELLA)?;
        let mp = at(names::MENTON)? - at("Gonion")?;
        angle_degrees(sn, mp)
    })();
    let n_me = distance(names::NASION, names::MENTON);
    let ans_me = distance(names::ANS, names::MENTON);
    let ratio = ans_me
        .zip(n_me)
        .and_then(|(a, b)| (b > 0.0).then_some(a / b));
    let item = |name, value, units| Measurement {
        name,
        value,
        sigma: None,
        units,
    };
    Measurements {
        items: vec![
            item("SNA", sna, "deg"),
            item("SNB", snb, "deg"),
            item("ANB", anb, "deg"),
            item("MP-SN", mp, "deg"),
            item("N-Me", n_me, "mm"),
            item("N-ANS", distance(names::NASION, names::ANS), "mm"),
            item("ANS-Me", ans_me, "mm"),
            item("S-Go", distance(names::SELLA, "Gonion"), "mm"),
            item("ANS-Me/N-Me", ratio, "ratio"),
        ],
        skeletal_class: anb.map(SkeletalClass::from_anb),
        plane,
        projected,
    }
}

/// The angle between two vectors in degrees; `None` if either is zero.
fn angle_degrees(a: DVec3, b: DVec3) -> Option<f64> {
    let (la, lb) = (a.length(), b.length());
    if la == 0.0 || lb == 0.0 || !(la * lb).is_finite() {
        return None;
    }
    Some((a.dot(b) / (la * lb)).clamp(-1.0, 1.0).acos().to_degrees())
}

/// Least-squares plane `(centroid, unit normal)`; `None` for fewer than three points or points
/// on a line.
fn fit_plane(points: &[DVec3]) -> Option<(DVec3, DVec3)> {
    if points.len() < 3 {
        return None;
    }
    let c = points.iter().sum::<DVec3>() / points.len() as f64;
    let mut m = [[0.0; 3]; 3];
    for p in points {
        let d = (*p - c).to_array();
        for (i, row) in m.iter_mut().enumerate() {
            for (j, value) in row.iter_mut().enumerate() {
                *value += d[i] * d[j];
            }
        }
    }
    let (values, vectors) = symmetric_eigen(m);
    let is_planar = values[1] > 1e-12 * values[0].max(f64::MIN_POSITIVE);
    if !is_planar || values.iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some((c, vectors.col(2).normalize()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cephalometry::Surface;

    fn located(name: &str, p: DVec3) -> Located {
        Located {
            name: name.into(),
            surface: Surface::Skull,
            position: p,
        }
    }

    /// A planar configuration with known angles: S at the origin, N 70 mm in front, A and B
    /// below N at the angles of a right triangle.
    #[test]
    fn angles_of_a_known_configuration() {
        let s = DVec3::ZERO;
        let n = DVec3::new(0.0, 0.0, 70.0);
        // ∠S-N-A = 90° − atan(5/50): A is 50 mm below N and 5 mm behind it.
        let a = DVec3::new(0.0, -50.0, 65.0);
        let b = DVec3::new(0.0, -90.0, 63.0);
        let me = DVec3::new(0.0, -120.0, 60.0);
        let go = DVec3::new(0.0, -80.0, 0.0);
        let landmarks = [
            located(names::SELLA, s),
            located(names::NASION, n),
            located(names::A_POINT, a),
            located(names::B_POINT, b),
            located(names::MENTON, me),
            located(names::GONION[0], go + DVec3::X * 45.0),
            located(names::GONION[1], go - DVec3::X * 45.0),
            located(names::ANS, DVec3::new(0.0, -45.0, 72.0)),
        ];
        let m = measure(&landmarks, 1.0);
        let sna = 90.0 - (5.0f64 / 50.0).atan().to_degrees();
        let snb = 90.0 - (7.0f64 / 90.0).atan().to_degrees();
        assert!((m.value("SNA").unwrap() - sna).abs() < 1e-9);
        assert!((m.value("SNB").unwrap() - snb).abs() < 1e-9);
        assert!((m.value("ANB").unwrap() - (sna - snb)).abs() < 1e-9);
        // S→N along +z, Go→Me = (0, −40, 60).
        let mp = (40.0f64 / 60.0).atan().to_degrees();
        assert!((m.value("MP-SN").unwrap() - mp).abs() < 1e-9);
        assert!((m.value("N-Me").unwrap() - n.distance(me)).abs() < 1e-9);
        assert!((m.value("S-Go").unwrap() - go.length()).abs() < 1e-9);
        assert_eq!(m.skeletal_class, Some(SkeletalClass::from_anb(sna - snb)));
        // Without Sella the angles that need it are missing, the rest remain.
        let m = measure(&landmarks[1..], 1.0);
        assert_eq!(m.value("SNA"), None);
        assert!(m.value("N-Me").is_some());
        assert_eq!(m.skeletal_class, None);
    }

    #[test]
    fn skeletal_class_boundaries() {
        assert_eq!(SkeletalClass::from_anb(0.0), SkeletalClass::I);
        assert_eq!(SkeletalClass::from_anb(4.0), SkeletalClass::I);
        assert_eq!(SkeletalClass::from_anb(4.01), SkeletalClass::II);
        assert_eq!(SkeletalClass::from_anb(-0.01), SkeletalClass::III);
    }
}
