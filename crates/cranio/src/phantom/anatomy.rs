//! The built-in phantom's anatomy as signed distance functions (mm; +y up, +z anterior, +x the
//! subject's left; origin near the centre of the braincase).
//!
//! The skull ([`SkullShape`]) is a smooth union of primitives in three groups — the cranium
//! (vault, brow and upper face, maxilla with its alveolar ridge, zygomatic bones and arches,
//! temporal and mastoid blocks, nasal bones), the upper and lower tooth rows, and the mandible
//! (body, chin, rami, condyles) — from which the brain cavity, the orbits, the nasal aperture and
//! the foramen magnum are subtracted. The foramen magnum joins the brain cavity to the outside, so
//! the inner and outer tables form one closed surface; the mandible's condyles are fused to the
//! temporal blocks, so the skull is one component. The bite is open by 4 mm so that the mandible
//! can rotate by a few degrees without the tooth rows touching.
//!
//! The skin ([`SkinShape`]) is the *filled* skull (no cavities, a mouth filler between the tooth
//! rows) offset by a smooth regional tissue-thickness field [`SkinShape::thickness`], smoothly
//! united with a nose, lips, ears, eyelids and a neck that is cut flat at the bottom.

use super::sdf::{capsule, ellipsoid, round_cone, smooth_subtract, smooth_union, smooth_union_all};
use glam::DVec3;

fn v(x: f64, y: f64, z: f64) -> DVec3 {
    DVec3::new(x, y, z)
}

/// Both sides of a left–right symmetric point.
fn mirrored(p: DVec3) -> [DVec3; 2] {
    [p, v(-p.x, p.y, p.z)]
}

/// Height of the occlusal surfaces: upper teeth end at `UPPER_BITE`, lower teeth at `LOWER_BITE`.
const UPPER_BITE: f64 = -94.0;
const LOWER_BITE: f64 = -98.0;

/// Distances of a point to the skull's primitive groups (unsmoothed between groups).
#[derive(Clone, Copy, Debug)]
pub struct SkullParts {
    pub cranium: f64,
    pub upper_teeth: f64,
    pub lower_teeth: f64,
    pub mandible: f64,
    /// The brain cavity solid (negative inside the cavity).
    pub cavity: f64,
    pub orbits: f64,
    pub nasal_aperture: f64,
    pub foramen: f64,
}

/// A tooth: ellipsoid centre and semi-axes.
#[derive(Clone, Copy, Debug)]
struct Tooth {
    center: DVec3,
    radii: DVec3,
}

/// The built-in skull.
#[derive(Clone, Debug)]
pub struct SkullShape {
    upper_teeth: Vec<Tooth>,
    lower_teeth: Vec<Tooth>,
    upper_ridge: Vec<DVec3>,
    lower_ridge: Vec<DVec3>,
    mandible_upper: Vec<DVec3>,
    mandible_lower: Vec<DVec3>,
}

/// Points `x ↦ (x, y, z0 − c·x²)` of a dental arch for `x` in `[−x_max, x_max]`, `n` per side
/// plus the midline, evenly spaced in x.
fn arch(y: f64, z0: f64, c: f64, x_max: f64, n: usize) -> Vec<DVec3> {
    (0..=2 * n)
        .map(|i| {
            let x = -x_max + x_max * i as f64 / n as f64;
            v(x, y, z0 - c * x * x)
        })
        .collect()
}

/// `count` teeth per side along the arch `z = z0 − c·x²`, evenly spaced in arc length from the
/// midline to `x_max`; incisors narrow, molars broad.
fn tooth_row(y: f64, z0: f64, c: f64, x_max: f64, count: usize) -> Vec<Tooth> {
    // Arc length table of the half arch.
    let samples = 400;
    let point = |x: f64| v(x, y, z0 - c * x * x);
    let mut lengths = vec![0.0];
    for i in 1..=samples {
        let (a, b) = (i - 1, i);
        let seg = point(x_max * a as f64 / samples as f64)
            .distance(point(x_max * b as f64 / samples as f64));
        lengths.push(lengths[i - 1] + seg);
    }
    let total = lengths[samples];
    let mut teeth = Vec::with_capacity(2 * count);
    for k in 0..count {
        let target = total * (k as f64 + 0.5) / count as f64;
        let i = lengths.partition_point(|&l| l < target).min(samples);
        let x = x_max * i as f64 / samples as f64;
        let molar = k as f64 / (count - 1).max(1) as f64; // 0 incisor … 1 molar
        let radii = v(3.6 + 1.0 * molar, 4.6, 3.2 + 1.8 * molar);
        for center in mirrored(point(x)) {
            teeth.push(Tooth { center, radii });
        }
    }
    teeth
}

impl Default for SkullShape {
    fn default() -> Self {
        Self::new()
    }
}

impl SkullShape {
    pub fn new() -> Self {
        let upper_y = UPPER_BITE + 4.6;
        let lower_y = LOWER_BITE - 4.6;
        Self {
            upper_teeth: tooth_row(upper_y, 88.0, 0.035, 30.0, 7),
            lower_teeth: tooth_row(lower_y, 86.0, 0.037, 29.0, 7),
            upper_ridge: arch(UPPER_BITE + 11.0, 86.0, 0.035, 30.0, 6),
            lower_ridge: arch(LOWER_BITE - 11.0, 84.0, 0.037, 29.0, 6),
            mandible_upper: arch(-112.0, 84.0, 0.04, 45.0, 6),
            mandible_lower: arch(-124.0, 84.0, 0.04, 45.0, 6),
        }
    }

    /// Distances to the primitive groups at `p`.
    pub fn parts(&self, p: DVec3) -> SkullParts {
        let chain = |points: &[DVec3], r: f64| {
            points
                .windows(2)
                .map(|w| capsule(p, w[0], w[1], r))
                .fold(f64::INFINITY, f64::min)
        };
        let teeth = |row: &[Tooth]| {
            smooth_union_all(row.iter().map(|t| ellipsoid(p, t.center, t.radii)), 1.5)
        };
        // Left–right symmetric primitives are evaluated at |x|.
        let m = v(p.x.abs(), p.y, p.z);

        let vault = ellipsoid(p, v(0.0, 15.0, -12.0), v(70.0, 72.0, 94.0));
        let brow = ellipsoid(p, v(0.0, -18.0, 62.0), v(54.0, 28.0, 26.0));
        let maxilla = ellipsoid(p, v(0.0, -62.0, 62.0), v(34.0, 24.0, 24.0));
        let ridge = chain(&self.upper_ridge, 7.0);
        let zygoma = ellipsoid(m, v(47.0, -42.0, 58.0), v(13.0, 12.0, 15.0));
        let arch = capsule(m, v(54.0, -40.0, 50.0), v(63.0, -34.0, 2.0), 5.0);
        let temporal = ellipsoid(m, v(52.0, -30.0, -10.0), v(17.0, 15.0, 20.0));
        let mastoid = ellipsoid(m, v(50.0, -50.0, -24.0), v(10.0, 12.0, 10.0));
        let nasal_bones = capsule(p, v(0.0, -12.0, 84.0), v(0.0, -36.0, 94.0), 5.0);
        let face = smooth_union_all([brow, maxilla, ridge, zygoma, nasal_bones], 6.0);
        let lateral = smooth_union_all([arch, temporal, mastoid], 4.0);
        let cranium = smooth_union(smooth_union(vault, face, 8.0), lateral, 5.0);

        let body = smooth_union(
            chain(&self.mandible_upper, 6.0),
            chain(&self.mandible_lower, 6.0),
            3.0,
        );
        let lower_ridge = chain(&self.lower_ridge, 6.5);
        let chin = ellipsoid(p, v(0.0, -124.0, 85.0), v(15.0, 10.0, 8.0));
        let ramus = smooth_union(
            capsule(m, v(46.0, -118.0, 3.0), v(48.0, -44.0, -6.0), 6.0),
            capsule(m, v(45.5, -108.0, 14.0), v(46.0, -64.0, 14.0), 5.5),
            6.0,
        );
        let condyle = ellipsoid(m, v(50.0, -41.0, -8.0), v(9.0, 5.0, 6.0));
        let mandible = smooth_union_all([body, lower_ridge, chin, ramus, condyle], 4.0);

        let inner = ellipsoid(p, v(0.0, 15.0, -12.0), v(63.5, 65.5, 87.5));
        let floor = (-16.0 + 0.35 * p.z) - p.y; // negative above the cranial floor
        let cavity = smooth_subtract(inner, -floor, 6.0);
        let orbits = ellipsoid(m, v(33.0, -30.0, 74.0), v(17.0, 15.0, 24.0));
        let nasal_aperture = ellipsoid(p, v(0.0, -55.0, 84.0), v(11.0, 16.0, 18.0));
        let foramen = capsule(p, v(0.0, -95.0, -25.0), v(0.0, -12.0, -25.0), 15.0);
        SkullParts {
            cranium,
            upper_teeth: teeth(&self.upper_teeth),
            lower_teeth: teeth(&self.lower_teeth),
            mandible,
            cavity,
            orbits,
            nasal_aperture,
            foramen,
        }
    }

    /// Signed distance of the skull (approximate away from the surface).
    pub fn distance(&self, p: DVec3) -> f64 {
        let q = self.parts(p);
        let solid = smooth_union(
            smooth_union(q.cranium, q.upper_teeth, 1.5),
            smooth_union(q.mandible, q.lower_teeth, 1.5),
            2.0,
        );
        let solid = smooth_subtract(solid, q.cavity, 2.0);
        let solid = smooth_subtract(solid, q.orbits, 3.0);
        let solid = smooth_subtract(solid, q.nasal_aperture, 3.0);
        smooth_subtract(solid, q.foramen, 3.0)
    }

    /// The skull without its cavities and with the bite closed by a mouth filler: what the skin
    /// is an offset of.
    pub fn filled_distance(&self, p: DVec3) -> f64 {
        let q = self.parts(p);
        let mouth = ellipsoid(p, v(0.0, -96.0, 76.0), v(30.0, 9.0, 14.0));
        smooth_union_all(
            [q.cranium, q.upper_teeth, q.mandible, q.lower_teeth, mouth],
            4.0,
        )
    }

    /// Weight of the mandible's motion at `p`, in `[0, 1]`: 1 on the mandible and lower teeth, 0
    /// on the cranium and upper teeth, blended smoothly over ±4 mm of their distance difference.
    pub fn mandible_weight(&self, p: DVec3) -> f64 {
        let q = self.parts(p);
        let cranium = q.cranium.min(q.upper_teeth);
        let mandible = q.mandible.min(q.lower_teeth);
        smoothstep(-4.0, 4.0, cranium - mandible)
    }
}

/// Hermite smoothstep of `x` from `edge0` (0) to `edge1` (1).
pub fn smoothstep(edge0: f64, edge1: f64, x: f64) -> f64 {
    let t = ((x - edge0) / (edge1 - edge0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Height of the flat cut at the bottom of the neck.
pub const NECK_CUT_Y: f64 = -150.0;

/// Distances of a point to the skin's features.
#[derive(Clone, Copy, Debug)]
pub struct SkinParts {
    /// The offset filled skull.
    pub base: f64,
    pub nose: f64,
    pub lips: f64,
    pub ears: f64,
    pub eyelids: f64,
    pub neck: f64,
}

/// A Gaussian bump of the tissue-thickness field: `amplitude · exp(−|p − center|² / (2 σ²))`.
#[derive(Clone, Copy, Debug)]
struct Bump {
    center: DVec3,
    sigma: f64,
    amplitude: f64,
}

/// The built-in head skin.
#[derive(Clone, Debug)]
pub struct SkinShape {
    skull: SkullShape,
    bumps: Vec<Bump>,
}

impl Default for SkinShape {
    fn default() -> Self {
        Self::new()
    }
}

/// Tissue thickness away from every bump (vault, temples, occiput), mm.
const BASE_THICKNESS: f64 = 6.0;

impl SkinShape {
    pub fn new() -> Self {
        let bump = |center: DVec3, sigma: f64, amplitude: f64| Bump {
            center,
            sigma,
            amplitude,
        };
        let mut bumps = vec![
            bump(v(0.0, 35.0, 80.0), 25.0, -1.0),   // forehead ≈ 5 mm
            bump(v(0.0, -12.0, 90.0), 10.0, -0.5),  // nasion ≈ 5.5 mm
            bump(v(0.0, -128.0, 88.0), 14.0, 5.5),  // chin ≈ 11 mm
            bump(v(0.0, -92.0, 92.0), 14.0, 7.0),   // lips ≈ 13 mm
            bump(v(0.0, -150.0, 40.0), 30.0, 10.0), // under the jaw
        ];
        for center in mirrored(v(48.0, -62.0, 55.0)) {
            bumps.push(bump(center, 22.0, 20.0)); // cheeks ≈ 20 mm (measured region mean)
        }
        Self {
            skull: SkullShape::new(),
            bumps,
        }
    }

    /// The regional tissue thickness of the template at `p`, mm.
    pub fn thickness(&self, p: DVec3) -> f64 {
        BASE_THICKNESS
            + self
                .bumps
                .iter()
                .map(|b| {
                    b.amplitude
                        * (-(p - b.center).length_squared() / (2.0 * b.sigma * b.sigma)).exp()
                })
                .sum::<f64>()
    }

    /// Distances to the skin's features at `p`.
    pub fn parts(&self, p: DVec3) -> SkinParts {
        let m = v(p.x.abs(), p.y, p.z);
        let base = self.skull.filled_distance(p) - self.thickness(p);
        let nose = smooth_union(
            round_cone(p, v(0.0, -16.0, 90.0), v(0.0, -50.0, 108.0), 5.0, 8.0),
            ellipsoid(m, v(13.0, -56.0, 98.0), v(8.0, 7.0, 9.0)),
            5.0,
        );
        let lips = smooth_union(
            ellipsoid(p, v(0.0, -84.0, 100.0), v(23.0, 8.0, 9.0)),
            ellipsoid(p, v(0.0, -101.0, 98.0), v(21.0, 7.0, 9.0)),
            3.0,
        );
        let ears = ellipsoid(m, v(76.0, -26.0, -8.0), v(6.0, 30.0, 17.0));
        let eyelids = ellipsoid(m, v(32.0, -29.0, 83.0), v(14.0, 9.0, 6.0));
        let neck = capsule(p, v(0.0, -55.0, -18.0), v(0.0, -220.0, -18.0), 54.0);
        SkinParts {
            base,
            nose,
            lips,
            ears,
            eyelids,
            neck,
        }
    }

    /// Signed distance of the closed head skin (approximate away from the surface).
    pub fn distance(&self, p: DVec3) -> f64 {
        let q = self.parts(p);
        let head = smooth_union_all([q.base, q.nose, q.lips, q.eyelids], 4.0);
        let head = smooth_union(head, q.ears, 3.0);
        let head = smooth_union(head, q.neck, 18.0);
        // Cut the neck flat: intersect with the half-space y > NECK_CUT_Y.
        smooth_subtract(head, p.y - NECK_CUT_Y, 2.0)
    }

    pub fn skull(&self) -> &SkullShape {
        &self.skull
    }
}
