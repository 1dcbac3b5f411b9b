//! A guided start: the skin template placed by the registration of the same CT's skull (a
//! deviation from the paper, which registers skull and skin each on its own, §3).
//!
//! The skull carries the shape of a head; soft tissue adds a thickness along the skin's normals.
//! So the deformation that takes the template skull onto a subject's skull, extended smoothly to
//! the template skin, is a start for the skin that already has the subject's proportions, jaw
//! and skull shape, in correspondence; what is left for the skin's own registration is the
//! tissue's thickness (the normal offset, [`super::NonrigidOptions::normal_offset_iterations`])
//! and the fine scale. Without it the skin's affine iterations take the tissue's uneven
//! thickening as a stretch of the whole head, and the featureless neck and cheeks slide
//! (phantom population, [`super::register`] with [`super::InitialAlignment::Guided`]; bench
//! `phantom_registration`).
//!
//! The field ([`SmoothField`]): `f(x) = A x + b + Σ_j w_j exp(−‖x − c_j‖² / 2σ²)`, fitted in the
//! template frame after the similarity of the skull registration is taken out: the affine part by
//! least squares over all guide vertices, then Gaussian radial basis functions on up to
//! [`GuideOptions::centres`] guide vertices (strided) interpolating the remainder, with a ridge
//! [`GuideOptions::ridge`] on the kernel matrix (dense Cholesky). An affine deformation of the
//! guide is reproduced exactly; far from the guide (the neck) the field falls back to its affine
//! part over a few `σ`. Entry points: [`guided_start`], [`SmoothField`].

use super::RegistrationError;
use crate::mesh::TriMesh;
use crate::procrustes::{fit_similarity, Similarity};
use faer::linalg::solvers::Solve;
use faer::Mat;
use glam::{DMat3, DVec3};
use rayon::prelude::*;

/// Options of [`guided_start`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuideOptions {
    /// Width `σ` of the radial basis functions (template frame, mm).
    pub sigma: f64,
    /// Most guide vertices used as centres (0: the affine part only).
    pub centres: usize,
    /// Ridge added to the kernel matrix's diagonal (its diagonal is 1): smooths the field
    /// instead of interpolating the guide's noise.
    pub ridge: f64,
}

impl Default for GuideOptions {
    fn default() -> Self {
        Self {
            sigma: 30.0,
            centres: 600,
            ridge: 0.01,
        }
    }
}

/// A smooth map of the template frame, `f(x) = A x + b + Σ_j w_j φ(‖x − c_j‖)` with a Gaussian
/// `φ` (module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct SmoothField {
    linear: DMat3,
    translation: DVec3,
    centres: Vec<DVec3>,
    weights: Vec<DVec3>,
    sigma: f64,
}

impl SmoothField {
    /// Fits `f(from_i) ≈ to_i` (both template frame).
    ///
    /// # Errors
    /// [`RegistrationError::Guide`] when the points are too few or coplanar, or not finite.
    ///
    /// # Panics
    /// If the slices differ in length.
    #[track_caller]
    pub fn fit(
        from: &[DVec3],
        to: &[DVec3],
        options: &GuideOptions,
    ) -> Result<Self, RegistrationError> {
        assert_eq!(from.len(), to.len(), "one target per guide point");
        let bad = |why: &str| RegistrationError::Guide(why.to_owned());
        if from.len() < 4 {
            return Err(bad("fewer than 4 guide points"));
        }
        if !from.iter().chain(to).all(|p| p.is_finite()) {
            return Err(bad("a guide point is not finite"));
        }
        // The affine part, in coordinates centred on the guide.
        let centre = from.iter().sum::<DVec3>() / from.len() as f64;
        let mut normal = Mat::<f64>::zeros(4, 4);
        let mut rhs = Mat::<f64>::zeros(4, 3);
        for (p, q) in from.iter().zip(to) {
            let x = affine_row(*p - centre);
            for a in 0..4 {
                for b in 0..4 {
                    normal[(a, b)] += x[a] * x[b];
                }
                for c in 0..3 {
                    rhs[(a, c)] += x[a] * q[c];
                }
            }
        }
        let Ok(cholesky) = normal.llt(faer::Side::Lower) else {
            return Err(bad("the guide points are coplanar"));
        };
        let solution = cholesky.solve(&rhs);
        let column = |c: usize| DVec3::new(solution[(0, c)], solution[(1, c)], solution[(2, c)]);
        // Rows of A are the columns of the solution's first three rows.
        let linear = DMat3::from_cols(column(0), column(1), column(2)).transpose();
        let translation = DVec3::new(solution[(3, 0)], solution[(3, 1)], solution[(3, 2)]);
        let translation = translation - linear * centre;
        let mut field = Self {
            linear,
            translation,
            centres: Vec::new(),
            weights: Vec::new(),
            sigma: options.sigma,
        };
        if options.centres == 0 {
            return Ok(field);
        }
        // The radial part interpolates the remainder at the strided centres.
        let stride = from.len().div_ceil(options.centres.max(1)).max(1);
        let chosen: Vec<usize> = (0..from.len()).step_by(stride).collect();
        let m = chosen.len();
        let centres: Vec<DVec3> = chosen.iter().map(|&i| from[i]).collect();
        let mut kernel = Mat::<f64>::zeros(m, m);
        let mut remainder = Mat::<f64>::zeros(m, 3);
        for (a, &i) in chosen.iter().enumerate() {
            for (b, c) in centres.iter().enumerate() {
                kernel[(a, b)] = field.basis(from[i], *c);
            }
            kernel[(a, a)] += options.ridge;
            let r = to[i] - field.affine(from[i]);
            for c in 0..3 {
                remainder[(a, c)] = r[c];
            }
        }
        let Ok(cholesky) = kernel.llt(faer::Side::Lower) else {
            return Err(bad(
                "the guide's kernel matrix is singular (raise the ridge)",
            ));
        };
        let weights = cholesky.solve(&remainder);
        field.weights = (0..m)
            .map(|a| DVec3::new(weights[(a, 0)], weights[(a, 1)], weights[(a, 2)]))
            .collect();
        field.centres = centres;
        Ok(field)
    }

    fn basis(&self, x: DVec3, centre: DVec3) -> f64 {
        (-x.distance_squared(centre) / (2.0 * self.sigma * self.sigma)).exp()
    }

    fn affine(&self, x: DVec3) -> DVec3 {
        self.linear * x + self.translation
    }

    /// `f(x)`.
    pub fn apply(&self, x: DVec3) -> DVec3 {
        let radial: DVec3 = (self.centres.iter().zip(&self.weights))
            .map(|(c, w)| self.basis(x, *c) * *w)
            .sum();
        self.affine(x) + radial
    }
}

fn affine_row(d: DVec3) -> [f64; 4] {
    [d.x, d.y, d.z, 1.0]
}

/// The vertices of `template` (template frame, the same as `guide_template`'s: a template pair)
/// moved by the smooth extension of the deformation `guide_template → guide_registered` (the
/// guide's registration, template topology, scan frame), in the scan frame: the start of
/// [`super::InitialAlignment::Guided`]. The registration's similarity is fitted first
/// (Umeyama, with scale) and the field in the template frame, so the scan's units and pose do
/// not matter.
///
/// # Errors
/// [`RegistrationError::Guide`] when the guide is degenerate, or `guide_registered` does not
/// have the guide template's vertex count.
pub fn guided_start(
    guide_template: &TriMesh,
    guide_registered: &[DVec3],
    template: &TriMesh,
    options: &GuideOptions,
) -> Result<Vec<DVec3>, RegistrationError> {
    if guide_registered.len() != guide_template.vertex_count() {
        return Err(RegistrationError::Guide(format!(
            "the guide registration has {} vertices but its template {}",
            guide_registered.len(),
            guide_template.vertex_count()
        )));
    }
    let scan_from_template: Similarity =
        fit_similarity(&guide_template.positions, guide_registered, None)
            .map_err(|e| RegistrationError::Guide(e.to_string()))?;
    let back = scan_from_template.inverse();
    let registered: Vec<DVec3> = guide_registered.iter().map(|&p| back.apply(p)).collect();
    let field = SmoothField::fit(&guide_template.positions, &registered, options)?;
    Ok(template
        .positions
        .par_iter()
        .map(|&p| scan_from_template.apply(field.apply(p)))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn cloud(seed: u64, n: usize) -> Vec<DVec3> {
        let mut rng = Rng::new(seed);
        let (low, high) = (
            DVec3::new(-80.0, -100.0, -90.0),
            DVec3::new(80.0, 100.0, 90.0),
        );
        (0..n).map(|_| rng.in_box(low, high)).collect()
    }

    fn mesh(points: Vec<DVec3>) -> TriMesh {
        TriMesh {
            positions: points,
            ..TriMesh::default()
        }
    }

    /// An affine deformation of the guide is reproduced exactly, at points away from it too.
    #[test]
    fn an_affine_guide_moves_the_template_affinely() {
        let guide = cloud(1, 500);
        let template = cloud(2, 300);
        let m = DMat3::from_cols(
            DVec3::new(1.05, 0.02, -0.01),
            DVec3::new(-0.03, 0.96, 0.04),
            DVec3::new(0.01, 0.0, 1.02),
        );
        let b = DVec3::new(3.0, -2.0, 5.0);
        let moved: Vec<DVec3> = guide.iter().map(|&p| m * p + b).collect();
        let start = guided_start(
            &mesh(guide),
            &moved,
            &mesh(template.clone()),
            &Default::default(),
        )
        .unwrap();
        let worst = (start.iter().zip(&template))
            .map(|(s, &p)| s.distance(m * p + b))
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "worst {worst} mm");
    }

    /// A smooth bend of the guide carries over to the template points among it (beside the
    /// affine fit alone, which misses the bend), and the start is the same in any scan frame:
    /// the guide's registration in metres and rotated gives the same start in that frame.
    #[test]
    fn a_smooth_guide_carries_over_in_any_frame() {
        let guide = cloud(3, 800);
        let template = cloud(4, 200);
        let bend = |p: DVec3| p + DVec3::new(0.0, 4.0 * (p.x / 60.0).sin(), 0.0003 * p.x * p.y);
        let moved: Vec<DVec3> = guide.iter().map(|&p| bend(p)).collect();
        let options = GuideOptions::default();
        let start = guided_start(
            &mesh(guide.clone()),
            &moved,
            &mesh(template.clone()),
            &options,
        )
        .unwrap();
        // Inside the guide's hull, away from its border.
        let inner: Vec<usize> = (0..template.len())
            .filter(|&i| {
                let p = template[i];
                p.x.abs() < 60.0 && p.y.abs() < 75.0 && p.z.abs() < 65.0
            })
            .collect();
        let rms = |points: &[DVec3]| {
            (inner
                .iter()
                .map(|&i| points[i].distance_squared(bend(template[i])))
                .sum::<f64>()
                / inner.len() as f64)
                .sqrt()
        };
        let affine_only = guided_start(
            &mesh(guide.clone()),
            &moved,
            &mesh(template.clone()),
            &GuideOptions {
                centres: 0,
                ..options
            },
        );
        let field_rms = rms(&start);
        eprintln!(
            "guide: {} inner points, field RMS {field_rms:.3} mm",
            inner.len()
        );
        assert!(inner.len() > 30);
        assert!(field_rms < 0.3, "field RMS {field_rms} mm");
        let affine_rms = rms(&affine_only.unwrap());
        eprintln!("affine only {affine_rms:.3} mm");
        assert!(field_rms < 0.1 * affine_rms);
        // The same guide registration in metres, rotated and shifted.
        let pose = Similarity {
            rotation: DMat3::from_axis_angle(DVec3::new(1.0, 2.0, -0.5).normalize(), 2.1),
            translation: DVec3::new(0.4, -1.2, 0.3),
            scale: 0.001,
        };
        let posed: Vec<DVec3> = moved.iter().map(|&p| pose.apply(p)).collect();
        let posed_start = guided_start(&mesh(guide), &posed, &mesh(template), &options).unwrap();
        let worst = (posed_start.iter().zip(&start))
            .map(|(a, &b)| a.distance(pose.apply(b)) / pose.scale)
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "worst {worst} mm");
    }

    #[test]
    fn a_mismatched_or_degenerate_guide_is_an_error() {
        let guide = cloud(5, 100);
        let template = mesh(cloud(6, 10));
        let short = guided_start(
            &mesh(guide.clone()),
            &guide[..99],
            &template,
            &Default::default(),
        );
        assert!(matches!(short, Err(RegistrationError::Guide(_))));
        let flat: Vec<DVec3> = guide.iter().map(|p| DVec3::new(p.x, p.y, 0.0)).collect();
        let degenerate = guided_start(&mesh(flat.clone()), &flat, &template, &Default::default());
        assert!(matches!(degenerate, Err(RegistrationError::Guide(_))));
    }
}
