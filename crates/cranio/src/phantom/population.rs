//! Synthetic subjects with known truth, from any template pair.
//!
//! A subject is the template deformed by `φ = displacement ∘ scale ∘ mandible`:
//! - mandible: rotation by θ about the hinge axis through the condyles, blended by the per-vertex
//!   mandible weight (skull: from the template; skin: the weight of the nearest skull point,
//!   smoothed over the skin);
//! - scale: a global anisotropic scale `diag(s)` about the skull's bounding-box centre,
//!   `s_i = 1 + σ_scale·n_i`;
//! - displacement: a smooth field of the kind [`Warp`] names: Gaussian RBFs on a coarse lattice
//!   over the head ([`super::field::VectorField`], the default), Gaussian RBFs at scattered
//!   centres ([`super::field::ScatteredField`]) or plane waves ([`super::field::WaveField`]).
//!
//! and a tissue-thickness change along the deformed skin's normals:
//! `Δt(x) = (f · exp(g(x)) − 1) · min(t₀(x), cap)`, with `f` lognormal (the "body weight"
//! factor), `g` a smooth regional RBF field, `t₀` the template skin's distance to the template
//! skull; `Δt` is limited so that thickness never drops below the floor, and a thickening to
//! [`CLEARANCE_FRACTION`] of the clearance (the distance to the deformed skin ahead along the
//! normal), so that two sheets growing towards each other never meet; and where the change
//! still turns a triangle by more than 60° against the deformed skin (a crease folding over:
//! the mouth, under the chin), the change at its corners shrinks by 0.7 until none does.
//! Without these limits the truth skins of heavy and thin subjects had turned-over triangles
//! and their CT observations were far from them (docs/benchmarks.md, "Phantom population");
//! what remains is the slit between swollen lips, deeper than the CT resolves.
//! Skull and skin share `φ`, so they stay consistent.
//!
//! A skin closed by a flat cut at the bottom of the neck (the built-in template's: where a CT's
//! field of view ends) keeps its cut in its plane: a heavier neck is not a longer one. Within
//! [`CUT_HOLD`] + [`CUT_BLEND`] of the cut face ([`cut_face`]) the change loses its vertical
//! part (all of it on the rim), and the cut face follows its rim by a harmonic fill of the rim's
//! change. Before, the cut moved down by the full change along its normal (up to ~10 mm for heavy
//! subjects) while the neck's sides moved sideways: a kink in the truth that no smooth
//! deformation reproduces, so the registered necks slid along their length (bench
//! `phantom_registration`; docs/benchmarks.md).
//!
//! The true tissue thickness of a subject (its `radii`) is, per `skull_outer` vertex, the exact
//! minimum distance from the truth skull vertex to the truth skin surface (BVH closest point),
//! `NaN` elsewhere.

use super::anatomy::smoothstep;
use super::field::{ScalarField, ScatteredField, VectorField, WaveField};
use super::TemplatePair;
use crate::fstt::outer::RayMesh;
use crate::laplace::cotangent_laplacian;
use crate::mesh::{Aabb, TriMesh};
use crate::registration::transferred_part_weights;
use crate::rng::Rng;
use crate::solve::FixedQuadratic;
use crate::spatial::{Bvh, KdTree};
use faer::Mat;
use glam::{DQuat, DVec3};
use rayon::prelude::*;

/// A thickening moves the skin at most this fraction of its clearance (module docs).
pub const CLEARANCE_FRACTION: f64 = 0.45;

/// Rounds of shrinking the thickness change at the corners of turned triangles (module docs);
/// after them the change there is below 10⁻⁴ of what it was.
const MAX_UNFOLD_ROUNDS: usize = 30;
const UNFOLD_SHRINK: f64 = 0.7;

/// Distance (mm) from a flat neck cut's face within which the thickness change is horizontal
/// (its rim: the rounded edge and a mesh spacing) …
pub const CUT_HOLD: f64 = 6.0;
/// … and over which it turns back to the normal (module docs).
pub const CUT_BLEND: f64 = 20.0;

/// A cut-face vertex lies within this height (mm) of the skin's lowest point …
const CUT_HEIGHT_TOLERANCE: f64 = 0.5;
/// … and its normal within ~32° of straight down (`−n_y ≥` this).
const CUT_NORMAL_DOWN: f64 = 0.85;

/// The family of the smooth displacement field (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Warp {
    /// Gaussian RBFs on a `displacement_lattice³` lattice over the head, width the lattice
    /// spacing, per-axis spread `displacement_sigma` at the centre.
    Lattice,
    /// `centers` Gaussian RBFs uniform in the head's box, widths uniform in `width_range` (mm),
    /// amplitudes `N(0, displacement_sigma²)` per axis.
    ScatteredRbf {
        centers: usize,
        width_range: [f64; 2],
    },
    /// `waves` plane waves with uniform directions and phases, wavelengths uniform in
    /// `wavelength_range` (mm), per-axis spread `displacement_sigma`.
    PlaneWaves {
        waves: usize,
        wavelength_range: [f64; 2],
    },
}

/// One subject's displacement field, of the kind its [`Warp`] names.
#[derive(Clone, Debug)]
pub enum Displacement {
    Lattice(VectorField),
    ScatteredRbf(ScatteredField),
    PlaneWaves(WaveField),
}

impl Displacement {
    fn random(rng: &mut Rng, bounds: &Aabb, options: &PopulationOptions) -> Self {
        let sigma = options.displacement_sigma;
        match options.warp {
            Warp::Lattice => Self::Lattice(VectorField::random(
                rng,
                bounds,
                options.displacement_lattice,
                sigma,
            )),
            Warp::ScatteredRbf {
                centers,
                width_range,
            } => Self::ScatteredRbf(ScatteredField::random(
                rng,
                bounds,
                centers,
                width_range,
                sigma,
            )),
            Warp::PlaneWaves {
                waves,
                wavelength_range,
            } => Self::PlaneWaves(WaveField::random(rng, waves, wavelength_range, sigma)),
        }
    }

    pub fn at(&self, p: DVec3) -> DVec3 {
        match self {
            Self::Lattice(field) => field.at(p),
            Self::ScatteredRbf(field) => field.at(p),
            Self::PlaneWaves(field) => field.at(p),
        }
    }
}

/// The shared deformation `φ = displacement ∘ scale ∘ mandible` of one subject (module docs):
/// skull and skin are both mapped by it, before the skin's tissue change.
#[derive(Clone, Debug)]
pub struct Deformation {
    /// Centre of the global scale.
    pub center: DVec3,
    /// Per-axis scale factors.
    pub scale: DVec3,
    /// Hinge point and rotation of the mandible (`None` without a mandible).
    pub hinge: Option<(DVec3, DQuat)>,
    pub displacement: Displacement,
}

impl Deformation {
    /// `φ(p)` for a point moving with the mandible by `mandible_weight` ∈ [0, 1].
    pub fn apply(&self, p: DVec3, mandible_weight: f64) -> DVec3 {
        let p = match self.hinge {
            Some((h, rotation)) if mandible_weight > 0.0 => {
                p + mandible_weight * (h + rotation * (p - h) - p)
            }
            _ => p,
        };
        let p = self.center + self.scale * (p - self.center);
        p + self.displacement.at(p)
    }
}

/// Spread of the population (standard deviations unless said otherwise).
#[derive(Clone, Debug)]
pub struct PopulationOptions {
    /// Relative per-axis skull scale spread (0.035 = 3.5 %).
    pub scale_sigma: f64,
    /// Per-axis spread of the smooth displacement field, mm.
    pub displacement_sigma: f64,
    /// RBF lattice points per axis of the displacement field ([`Warp::Lattice`]).
    pub displacement_lattice: usize,
    /// The family of the displacement field.
    pub warp: Warp,
    /// Spread of the mandible rotation, degrees (opening positive).
    pub mandible_sigma_degrees: f64,
    /// Mandible rotation limits, degrees: `[closing, opening]` (closing is limited by the bite gap).
    pub mandible_range_degrees: [f64; 2],
    /// Spread of log(body-weight factor) `f`.
    pub weight_sigma: f64,
    /// Spread of the regional log-thickness field `g`.
    pub regional_sigma: f64,
    /// RBF lattice points per axis of `g`.
    pub regional_lattice: usize,
    /// Thickness never drops below this (mm) where the template has at least this much.
    pub thickness_floor: f64,
    /// Template thickness above this (mm; nose, ears) changes as if it were this.
    pub thickness_cap: f64,
}

impl Default for PopulationOptions {
    fn default() -> Self {
        Self {
            scale_sigma: 0.035,
            displacement_sigma: 2.5,
            displacement_lattice: 3,
            warp: Warp::Lattice,
            mandible_sigma_degrees: 2.0,
            mandible_range_degrees: [-1.5, 5.0],
            weight_sigma: 0.18,
            regional_sigma: 0.12,
            regional_lattice: 4,
            thickness_floor: 1.5,
            thickness_cap: 20.0,
        }
    }
}

impl PopulationOptions {
    /// The same population without tissue-thickness change (`f = 1`, `g = 0`): subject `index`
    /// keeps its skull (the random draws are the same), and its skin is the template skin moved
    /// by `φ` alone. Against the true skin it measures the skull → face error that the tissue
    /// change, which the skull does not determine, leaves to any estimate from the skull.
    pub fn without_tissue_change(&self) -> Self {
        Self {
            weight_sigma: 0.0,
            regional_sigma: 0.0,
            ..self.clone()
        }
    }
}

/// The random parameters of one subject.
#[derive(Clone, Debug, PartialEq)]
pub struct SubjectParameters {
    pub index: usize,
    /// Per-axis scale factors.
    pub scale: DVec3,
    /// Mandible rotation about the hinge axis, degrees (0 without a mandible).
    pub mandible_degrees: f64,
    /// Body-weight factor `f` of the tissue thickness.
    pub weight_factor: f64,
}

/// One synthetic subject: truth meshes in template topology and the template frame.
#[derive(Clone, Debug)]
pub struct Subject {
    pub parameters: SubjectParameters,
    /// `#V_skull` vertices, template skull faces.
    pub skull: TriMesh,
    /// `#V_skin` vertices, template skin faces.
    pub skin: TriMesh,
    /// `#V_skull` true tissue thickness (mm), `NaN` outside `skull_outer`.
    pub radii: Vec<f64>,
}

/// A template prepared for generating many subjects.
#[derive(Clone, Debug)]
pub struct Population<'a> {
    template: &'a TemplatePair,
    options: PopulationOptions,
    /// Centre of the global scale.
    center: DVec3,
    /// Region of the random fields.
    bounds: Aabb,
    /// `#V_skin` template tissue thickness t₀.
    skin_thickness: Vec<f64>,
    /// `#V_skin` mandible weights (empty without a mandible).
    skin_mandible_weights: Vec<f64>,
    /// `#V_skull` membership of `skull_outer`.
    is_outer: Vec<bool>,
    /// The skin's flat neck cut, when it has one (module docs).
    cut: Option<NeckCut>,
}

/// The flat cut at the bottom of a closed skin's neck and the fill that carries its rim's
/// thickness change over it.
#[derive(Clone, Debug)]
struct NeckCut {
    /// Per skin vertex, how much of the change's vertical part goes: 1 within [`CUT_HOLD`] of
    /// the cut face, 0 from [`CUT_HOLD`] + [`CUT_BLEND`] away (template frame, +y up).
    horizontal: Vec<f64>,
    /// Harmonic fill over the cut face, the rest of the skin fixed.
    fill: FixedQuadratic,
}

/// The vertices of `skin` on a flat cut at the bottom (+y up, DESIGN.md): within 0.5 mm of the
/// lowest vertex's height, with normals within ~32° of straight down. Empty for a skin open at
/// the neck or rounded at the bottom.
pub fn cut_face(skin: &TriMesh) -> Vec<bool> {
    let lowest = (skin.positions.iter()).fold(f64::INFINITY, |m, p| m.min(p.y));
    (skin.positions.iter().zip(skin.vertex_normals()))
        .map(|(p, n)| p.y <= lowest + CUT_HEIGHT_TOLERANCE && -n.y >= CUT_NORMAL_DOWN)
        .collect()
}

impl NeckCut {
    /// `None` without a cut face, or when its fill cannot be set up (a cut face that reaches
    /// no other vertex): the change then stays along the normals everywhere.
    fn new(skin: &TriMesh) -> Option<Self> {
        let is_cut = cut_face(skin);
        if !is_cut.contains(&true) {
            return None;
        }
        // By the distance to the cut face, not the height above it: the skin under the chin
        // may hang lower than CUT_BLEND above the cut, yet is far from it.
        let cut_points: Vec<DVec3> = (skin.positions.iter().zip(&is_cut))
            .filter(|(_, &c)| c)
            .map(|(p, _)| *p)
            .collect();
        let tree = KdTree::new(&cut_points);
        let horizontal = (skin.positions.par_iter())
            .map(|&p| {
                tree.nearest_within(p, CUT_HOLD + CUT_BLEND)
                    .map_or(0.0, |(_, d)| {
                        1.0 - smoothstep(CUT_HOLD, CUT_HOLD + CUT_BLEND, d)
                    })
            })
            .collect();
        let is_fixed: Vec<bool> = is_cut.iter().map(|c| !c).collect();
        let fill = FixedQuadratic::harmonic(
            cotangent_laplacian(skin).as_ref(),
            &is_fixed,
            "neck cut fill",
        )
        .ok()?;
        Some(Self { horizontal, fill })
    }

    /// The direction a thickening moves skin vertex `v` with normal `n`: `n` without its
    /// vertical part at the cut, `n` away from it.
    fn direction(&self, v: usize, n: DVec3) -> DVec3 {
        n - self.horizontal[v] * n.y * DVec3::Y
    }

    /// `moves` with the cut face's rows replaced by the harmonic fill of the others.
    fn fill(&self, moves: Vec<DVec3>) -> Vec<DVec3> {
        let values = Mat::from_fn(moves.len(), 3, |i, j| moves[i][j]);
        match self.fill.solve(None, values.as_ref()) {
            Ok(x) => (0..moves.len())
                .map(|i| DVec3::new(x[(i, 0)], x[(i, 1)], x[(i, 2)]))
                .collect(),
            // Non-finite changes: leave them to the caller's checks.
            Err(_) => moves,
        }
    }
}

impl<'a> Population<'a> {
    pub fn new(template: &'a TemplatePair, options: &PopulationOptions) -> Self {
        let skull_bvh = Bvh::new(&template.skull);
        let skin_thickness = (template.skin.positions.par_iter())
            .map(|&p| skull_bvh.closest_point(p).map_or(0.0, |h| h.distance))
            .collect();
        let skin_mandible_weights = template.skin_mandible_weights().unwrap_or_default();
        let mut is_outer = vec![false; template.skull.vertex_count()];
        for &v in template
            .masks
            .get("skull_outer")
            .map(Vec::as_slice)
            .unwrap_or(&[])
        {
            is_outer[v as usize] = true;
        }
        let skull_box = template.skull.bounding_box();
        Self {
            template,
            options: options.clone(),
            center: skull_box.center(),
            bounds: template.skin.bounding_box().union(skull_box).expanded(10.0),
            skin_thickness,
            skin_mandible_weights,
            is_outer,
            cut: NeckCut::new(&template.skin),
        }
    }

    /// The template tissue thickness t₀ per skin vertex.
    pub fn skin_thickness(&self) -> &[f64] {
        &self.skin_thickness
    }

    /// The random draws of subject `index`: parameters, shared deformation, regional
    /// log-thickness field `g`.
    fn draw(&self, seed: u64, index: usize) -> (SubjectParameters, Deformation, ScalarField) {
        let o = &self.options;
        let mut rng = Rng::new(seed).fork(index as u64);
        let scale = DVec3::ONE + o.scale_sigma * rng.normal_vec3();
        let mandible_degrees = match self.template.mandible {
            Some(_) => (o.mandible_sigma_degrees * rng.normal())
                .clamp(o.mandible_range_degrees[0], o.mandible_range_degrees[1]),
            None => 0.0,
        };
        let weight_factor = (o.weight_sigma * rng.normal()).exp();
        let displacement = Displacement::random(&mut rng, &self.bounds, o);
        let regional =
            ScalarField::random(&mut rng, &self.bounds, o.regional_lattice, o.regional_sigma);
        let hinge = self.template.mandible.as_ref().map(|m| {
            let rotation =
                DQuat::from_axis_angle(m.hinge_axis.normalize(), mandible_degrees.to_radians());
            (m.hinge_point, rotation)
        });
        let parameters = SubjectParameters {
            index,
            scale,
            mandible_degrees,
            weight_factor,
        };
        let deformation = Deformation {
            center: self.center,
            scale,
            hinge,
            displacement,
        };
        (parameters, deformation, regional)
    }

    /// The deformation `φ` that subject `index` shares between skull and skin.
    pub fn deformation(&self, seed: u64, index: usize) -> Deformation {
        self.draw(seed, index).1
    }

    /// Subject `index` of the population with seed `seed`: determined by `(seed, index)` alone.
    pub fn subject(&self, seed: u64, index: usize) -> Subject {
        let o = &self.options;
        let (parameters, deformation, regional) = self.draw(seed, index);
        let weight_factor = parameters.weight_factor;
        let phi = |p: DVec3, mandible_weight: f64| deformation.apply(p, mandible_weight);
        let weight_of = |weights: Option<&Vec<f64>>, v: usize| weights.map_or(0.0, |w| w[v]);

        let skull_weights = self.template.mandible.as_ref().map(|m| &m.skull_weights);
        let skull_positions: Vec<DVec3> = (0..self.template.skull.vertex_count())
            .into_par_iter()
            .map(|v| {
                phi(
                    self.template.skull.positions[v],
                    weight_of(skull_weights, v),
                )
            })
            .collect();
        let skin_weights =
            (!self.skin_mandible_weights.is_empty()).then_some(&self.skin_mandible_weights);
        let deformed_skin = TriMesh {
            positions: (0..self.template.skin.vertex_count())
                .into_par_iter()
                .map(|v| phi(self.template.skin.positions[v], weight_of(skin_weights, v)))
                .collect(),
            faces: self.template.skin.faces.clone(),
            colors: None,
        };
        let normals = deformed_skin.vertex_normals();
        // Where a thickening moves each vertex: along the normal, horizontal near a neck cut.
        let directions: Vec<DVec3> = match &self.cut {
            Some(cut) => (normals.iter().enumerate())
                .map(|(v, &n)| cut.direction(v, n))
                .collect(),
            None => normals.clone(),
        };
        let ahead = RayMesh::new(&deformed_skin);
        let mut changes: Vec<f64> = (0..deformed_skin.vertex_count())
            .into_par_iter()
            .map(|v| {
                let p0 = self.template.skin.positions[v];
                let t0 = self.skin_thickness[v];
                let factor = weight_factor * regional.at(p0).exp();
                let change = (factor - 1.0) * t0.min(o.thickness_cap);
                let lowest = t0.min(o.thickness_floor) - t0;
                let (p, n) = (deformed_skin.positions[v], normals[v]);
                let change = change.max(lowest);
                if change <= 0.0 {
                    return change;
                }
                // The clearance: how far the skin ahead is along the normal.
                match ahead.first_hit(p + 1e-4 * n, n, change / CLEARANCE_FRACTION) {
                    Some(gap) => change.min(CLEARANCE_FRACTION * gap),
                    None => change,
                }
            })
            .collect();
        let offset = |changes: &[f64]| -> Vec<DVec3> {
            let moves: Vec<DVec3> = (directions.iter().zip(changes))
                .map(|(&d, &c)| d * c)
                .collect();
            let moves = match &self.cut {
                Some(cut) => cut.fill(moves),
                None => moves,
            };
            (deformed_skin.positions.iter().zip(moves))
                .map(|(&p, m)| p + m)
                .collect()
        };
        // Where the change turns a triangle by more than 60° (a crease folds: the mouth, under
        // the chin), its corners change less, until none does.
        let reference = deformed_skin.face_normals();
        let mut candidate = deformed_skin.clone();
        for _ in 0..MAX_UNFOLD_ROUNDS {
            candidate.positions = offset(&changes);
            let mut is_folding = vec![false; changes.len()];
            for (face, (now, before)) in
                (candidate.faces.iter()).zip(candidate.face_normals().iter().zip(&reference))
            {
                if now.dot(*before) < 0.5 {
                    face.iter().for_each(|&v| is_folding[v as usize] = true);
                }
            }
            if !is_folding.contains(&true) {
                break;
            }
            for (c, _) in changes.iter_mut().zip(&is_folding).filter(|(_, &f)| f) {
                *c *= UNFOLD_SHRINK;
            }
        }
        let skin_positions = offset(&changes);

        let skull = TriMesh {
            positions: skull_positions,
            faces: self.template.skull.faces.clone(),
            colors: None,
        };
        let skin = TriMesh {
            positions: skin_positions,
            faces: self.template.skin.faces.clone(),
            colors: None,
        };
        let radii = true_thickness(&skull, &skin, &self.is_outer);
        Subject {
            parameters,
            skull,
            skin,
            radii,
        }
    }
}

impl TemplatePair {
    /// Per skin vertex, how much it moves with the mandible: the mandible weight of its nearest
    /// skull point, smoothed over the skin ([`crate::registration::transferred_part_weights`]).
    /// The subjects' skin follows their mandible rotation by these weights; a registration can
    /// fit the same motion ([`crate::registration::NonrigidOptions::part_weights`]). `None`
    /// without a mandible.
    pub fn skin_mandible_weights(&self) -> Option<Vec<f64>> {
        let mandible = self.mandible.as_ref()?;
        Some(transferred_part_weights(
            &self.skull,
            &mandible.skull_weights,
            &self.skin,
        ))
    }
}

/// Subject `index` of the population `(template, options, seed)` (one-off form of
/// [`Population::subject`]; prepare a [`Population`] for many subjects).
pub fn generate_subject(
    template: &TemplatePair,
    options: &PopulationOptions,
    seed: u64,
    index: usize,
) -> Subject {
    Population::new(template, options).subject(seed, index)
}

/// Per skull vertex with `is_outer`, the distance to the nearest point of `skin`; `NaN` elsewhere.
pub fn true_thickness(skull: &TriMesh, skin: &TriMesh, is_outer: &[bool]) -> Vec<f64> {
    let bvh = Bvh::new(skin);
    skull
        .positions
        .par_iter()
        .zip(is_outer.par_iter())
        .map(|(&p, &outer)| {
            if outer {
                bvh.closest_point(p).map_or(f64::NAN, |h| h.distance)
            } else {
                f64::NAN
            }
        })
        .collect()
}
