//! Smooth random fields for the population: sums of Gaussian radial basis functions on a coarse
//! lattice, `f(x) = Σ_k a_k · exp(−|x − c_k|² / (2ρ²))` with `ρ` the lattice spacing and random
//! amplitudes `a_k` scaled so that `f` has the requested standard deviation at the lattice centre.
//!
//! Two other displacement families for the population presets ([`super::population::Warp`]):
//! - [`ScatteredField`]: Gaussian RBFs at random centres with random widths,
//!   `d(x) = Σ_k a_k · exp(−|x − c_k|² / (2ρ_k²))`, `a_k ~ N(0, σ²)` per axis;
//! - [`WaveField`]: a sum of plane waves, `d(x) = Σ_k a_k · sin(2π u_k·x / λ_k + φ_k)`, global
//!   and non-local (no basis function has a centre), per-axis spread σ.

use crate::mesh::Aabb;
use crate::rng::Rng;
use glam::DVec3;

/// Gaussian RBF lattice shared by [`ScalarField`] and [`VectorField`].
#[derive(Clone, Debug)]
struct Lattice {
    centers: Vec<DVec3>,
    /// `1 / (2ρ²)`.
    falloff: f64,
}

impl Lattice {
    /// `n × n × n` centres spanning `bounds` (corners included; `n ≥ 2`).
    fn new(bounds: &Aabb, n: usize) -> Self {
        let n = n.max(2);
        let step = bounds.extent() / (n - 1) as f64;
        let mut centers = Vec::with_capacity(n * n * n);
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    centers.push(bounds.min + step * DVec3::new(i as f64, j as f64, k as f64));
                }
            }
        }
        let rho = step.max_element();
        Self {
            centers,
            falloff: 1.0 / (2.0 * rho * rho),
        }
    }

    fn weights(&self, p: DVec3) -> impl Iterator<Item = f64> + '_ {
        self.centers
            .iter()
            .map(move |c| (-(p - *c).length_squared() * self.falloff).exp())
    }

    /// `1 / √(Σ_k w_k(x)²)` at the lattice centre: unit-variance amplitudes times this give a field
    /// of unit variance there.
    fn normalisation(&self) -> f64 {
        let center = self.centers.iter().sum::<DVec3>() / self.centers.len() as f64;
        1.0 / self.weights(center).map(|w| w * w).sum::<f64>().sqrt()
    }
}

/// A smooth random scalar field.
#[derive(Clone, Debug)]
pub struct ScalarField {
    lattice: Lattice,
    amplitudes: Vec<f64>,
}

impl ScalarField {
    /// A field over `bounds` with `n³` centres and standard deviation ≈ `sigma`.
    pub fn random(rng: &mut Rng, bounds: &Aabb, n: usize, sigma: f64) -> Self {
        let lattice = Lattice::new(bounds, n);
        let scale = sigma * lattice.normalisation();
        let amplitudes = (0..lattice.centers.len())
            .map(|_| scale * rng.normal())
            .collect();
        Self {
            lattice,
            amplitudes,
        }
    }

    pub fn at(&self, p: DVec3) -> f64 {
        self.lattice
            .weights(p)
            .zip(&self.amplitudes)
            .map(|(w, a)| w * a)
            .sum()
    }
}

/// A smooth random displacement field.
#[derive(Clone, Debug)]
pub struct VectorField {
    lattice: Lattice,
    amplitudes: Vec<DVec3>,
}

impl VectorField {
    /// A field over `bounds` with `n³` centres and per-axis standard deviation ≈ `sigma`.
    pub fn random(rng: &mut Rng, bounds: &Aabb, n: usize, sigma: f64) -> Self {
        let lattice = Lattice::new(bounds, n);
        let scale = sigma * lattice.normalisation();
        let amplitudes = (0..lattice.centers.len())
            .map(|_| scale * rng.normal_vec3())
            .collect();
        Self {
            lattice,
            amplitudes,
        }
    }

    pub fn at(&self, p: DVec3) -> DVec3 {
        self.lattice
            .weights(p)
            .zip(&self.amplitudes)
            .map(|(w, a)| w * *a)
            .sum()
    }
}

/// Gaussian RBF displacements at scattered centres (module docs).
#[derive(Clone, Debug)]
pub struct ScatteredField {
    /// `#centres` RBF centres, uniform in the bounds.
    pub centers: Vec<DVec3>,
    /// `#centres` widths ρ_k, mm.
    pub widths: Vec<f64>,
    /// `#centres` amplitudes, mm.
    pub amplitudes: Vec<DVec3>,
}

impl ScatteredField {
    /// `count` centres uniform in `bounds`, widths uniform in `width_range` (mm), amplitudes
    /// `N(0, σ²)` per axis.
    pub fn random(
        rng: &mut Rng,
        bounds: &Aabb,
        count: usize,
        width_range: [f64; 2],
        sigma: f64,
    ) -> Self {
        let mut field = Self {
            centers: Vec::with_capacity(count),
            widths: Vec::with_capacity(count),
            amplitudes: Vec::with_capacity(count),
        };
        for _ in 0..count {
            field.centers.push(rng.in_box(bounds.min, bounds.max));
            field.widths.push(rng.range(width_range[0], width_range[1]));
            field.amplitudes.push(sigma * rng.normal_vec3());
        }
        field
    }

    pub fn at(&self, p: DVec3) -> DVec3 {
        (self.centers.iter().zip(&self.widths).zip(&self.amplitudes))
            .map(|((c, rho), a)| (-(p - *c).length_squared() / (2.0 * rho * rho)).exp() * *a)
            .sum()
    }
}

/// A sum of random plane waves (module docs).
#[derive(Clone, Debug)]
pub struct WaveField {
    /// `#waves` wave vectors `2π u_k / λ_k`, 1/mm.
    pub wave_vectors: Vec<DVec3>,
    /// `#waves` phases φ_k.
    pub phases: Vec<f64>,
    /// `#waves` amplitudes, mm.
    pub amplitudes: Vec<DVec3>,
}

impl WaveField {
    /// `count` waves with uniform directions, wavelengths uniform in `wavelength_range` (mm),
    /// uniform phases and amplitudes `N(0, 2σ²/count)` per axis, so that each axis of `d` has
    /// spread σ (a sine's mean square is ½).
    pub fn random(rng: &mut Rng, count: usize, wavelength_range: [f64; 2], sigma: f64) -> Self {
        let spread = sigma * (2.0 / count.max(1) as f64).sqrt();
        let mut field = Self {
            wave_vectors: Vec::with_capacity(count),
            phases: Vec::with_capacity(count),
            amplitudes: Vec::with_capacity(count),
        };
        for _ in 0..count {
            let wavelength = rng.range(wavelength_range[0], wavelength_range[1]);
            field
                .wave_vectors
                .push(rng.unit_vec3() * (std::f64::consts::TAU / wavelength));
            field.phases.push(rng.range(0.0, std::f64::consts::TAU));
            field.amplitudes.push(spread * rng.normal_vec3());
        }
        field
    }

    pub fn at(&self, p: DVec3) -> DVec3 {
        (self
            .wave_vectors
            .iter()
            .zip(&self.phases)
            .zip(&self.amplitudes))
        .map(|((k, phase), a)| (k.dot(p) + phase).sin() * *a)
        .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_have_the_requested_spread_and_are_smooth() {
        let bounds = Aabb {
            min: DVec3::splat(-100.0),
            max: DVec3::splat(100.0),
        };
        // Spread over many independent fields at the centre.
        let mut rng = Rng::new(11);
        let values: Vec<f64> = (0..400)
            .map(|_| ScalarField::random(&mut rng, &bounds, 4, 0.5).at(DVec3::ZERO))
            .collect();
        let sd = (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt();
        assert!((sd - 0.5).abs() < 0.06, "sd {sd}");
        // Smoothness: the gradient is bounded by amplitude / spacing scale.
        let field = VectorField::random(&mut rng, &bounds, 3, 3.0);
        let h = 1.0;
        for i in 0..50 {
            let p = DVec3::new(-90.0 + 3.6 * i as f64, 10.0, -20.0);
            let change = (field.at(p + DVec3::X * h) - field.at(p)).length() / h;
            assert!(change < 0.2, "gradient {change} at {p}");
        }
    }
}
