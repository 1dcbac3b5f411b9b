//! Eq. 5 and its partial contractions, fast.
//!
//! `X = X̄ + M ×_skull w_skull ×_fstt w_fstt` reads each core slab `M_v` (`r_skull·r_fstt` f32
//! values) once and dots it with the outer product `W = w_skull ⊗ w_fstt` (precomputed, stays in
//! L1). That is both contractions in one pass: on the paper's full 281,088 × 64 × 32 model
//! the core is 2.3 GB and the evaluation is bound by memory bandwidth, so one streaming pass beats
//! contracting one mode after the other (which writes and rereads an intermediate).
//!
//! Accuracy and speed: `W` is rounded to f32 and each slab is dotted with it in f32 with eight
//! independent lanes (SIMD-friendly: no conversions in the inner loop), in blocks of
//! [`F32_BLOCK`] values whose sums are added in f64; then `X̄ + Σ` is rounded once to f32. A lane
//! sums at most `F32_BLOCK / 8` products, so the error stays within a few f32 roundings of the
//! deviation (≪ 1 µm on mm-scale models), while the inner loop runs at twice the f64 width; on a
//! 2-core machine the f64 version was compute-bound, this one is bound by reading the core.
//!
//! The slab loop runs through `pulp::Arch::dispatch` ([`SlabDots`]): compiled for the best
//! instruction set found at run time (AVX2 on x86-64) without `unsafe`; the lanes fix the order
//! of the additions, so the result does not depend on the instruction set.
//!
//! Parallel: rayon over fixed chunks of coordinates; every output value is computed by one
//! thread in a fixed order, so results are bit-identical for any thread count.
//!
//! [`SkullCache`]: for a slider over FSTT with a fixed skull, `B(w_skull) = M ×_skull w_skull`
//! (`d_vert × r_fstt`) is computed once; each FSTT change is then `X̄ + B w_fstt`. [`FsttCache`]
//! is the same for a skull slider: `A(w_fstt) = M ×_fstt w_fstt`, then `X̄ + A w_skull`.

use super::{MultilinearModel, SkullFactor};
use rayon::prelude::*;

/// Output coordinates per parallel task.
const COORDS_PER_TASK: usize = 2048;

/// Products summed in f32 before a block sum is added in f64 (see the module doc).
const F32_BLOCK: usize = 256;

/// `Σ_i x_i y_i` in f32 with eight lanes, summed pairwise (`x`, `y` at most a few hundred long).
#[inline(always)]
fn dot_f32(x: &[f32], y: &[f32]) -> f32 {
    debug_assert_eq!(x.len(), y.len());
    let mut lanes = [0.0f32; 8];
    let (xc, yc) = (x.chunks_exact(8), y.chunks_exact(8));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (a, b) in xc.zip(yc) {
        for i in 0..8 {
            lanes[i] += a[i] * b[i];
        }
    }
    for (i, (&a, &b)) in xr.iter().zip(yr).enumerate() {
        lanes[i] += a * b;
    }
    let quads = [
        lanes[0] + lanes[4],
        lanes[1] + lanes[5],
        lanes[2] + lanes[6],
        lanes[3] + lanes[7],
    ];
    (quads[0] + quads[2]) + (quads[1] + quads[3])
}

/// `Σ_i x_i y_i`: f32 blocks of [`F32_BLOCK`] products, block sums added in f64.
#[inline(always)]
fn blocked_dot(x: &[f32], y: &[f32]) -> f64 {
    x.chunks(F32_BLOCK)
        .zip(y.chunks(F32_BLOCK))
        .map(|(a, b)| f64::from(dot_f32(a, b)))
        .sum()
}

/// `Σ_i x_i y_i` with f64 accumulation in eight lanes, summed pairwise.
#[inline]
fn dot(x: &[f32], y: &[f64]) -> f64 {
    debug_assert_eq!(x.len(), y.len());
    let mut lanes = [0.0f64; 8];
    let (xc, yc) = (x.chunks_exact(8), y.chunks_exact(8));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (a, b) in xc.zip(yc) {
        for i in 0..8 {
            lanes[i] += a[i] as f64 * b[i];
        }
    }
    for (i, (&a, &b)) in xr.iter().zip(yr).enumerate() {
        lanes[i] += a as f64 * b;
    }
    let quads = [
        lanes[0] + lanes[4],
        lanes[1] + lanes[5],
        lanes[2] + lanes[6],
        lanes[3] + lanes[7],
    ];
    (quads[0] + quads[2]) + (quads[1] + quads[3])
}

/// One task of [`MultilinearModel::evaluate`]: `out[i] = mean[i] + slab_i · outer`. Run through
/// `pulp::Arch::dispatch`, so the (auto-vectorised) loop is compiled for the best instruction
/// set the CPU has (AVX2 on x86-64 when present), chosen at run time, without `unsafe`.
struct SlabDots<'a> {
    out: &'a mut [f32],
    mean: &'a [f32],
    core: &'a [f32],
    outer: &'a [f32],
}

impl pulp::WithSimd for SlabDots<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        let slab = self.outer.len();
        for ((x, &m), values) in self
            .out
            .iter_mut()
            .zip(self.mean)
            .zip(self.core.chunks_exact(slab))
        {
            *x = (m as f64 + blocked_dot(values, self.outer)) as f32;
        }
    }
}

/// One task of [`MultilinearModel::contract_both_rows`]: per core row, `a = slab · u` (one dot
/// per skull mode) and `b = vᵀ slab` (an axpy per skull mode), both from one read of the slab,
/// accumulated in f64.
struct SlabBoth<'a> {
    a: &'a mut [f64],
    b: &'a mut [f64],
    core: &'a [f32],
    u: &'a [f64],
    v: &'a [f64],
}

impl pulp::WithSimd for SlabBoth<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        let (rs, rf) = (self.v.len(), self.u.len());
        for ((a, b), slab) in self
            .a
            .chunks_exact_mut(rs)
            .zip(self.b.chunks_exact_mut(rf))
            .zip(self.core.chunks_exact(rs * rf))
        {
            b.iter_mut().for_each(|x| *x = 0.0);
            for ((a, row), &v) in a.iter_mut().zip(slab.chunks_exact(rf)).zip(self.v) {
                *a = dot(row, self.u);
                b.iter_mut()
                    .zip(row)
                    .for_each(|(x, &m)| *x += v * f64::from(m));
            }
        }
    }
}

/// `B(w_skull)` for fast re-evaluation at many `w_fstt` (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct SkullCache {
    /// The skull weights the cache was built for (`r_skull`).
    pub w_skull: Vec<f64>,
    /// `M ×_skull w_skull`: `d_vert × r_fstt`, row-major (`v · r_fstt + f`), f32.
    pub contracted: Vec<f32>,
}

/// `A(w_fstt)` for fast re-evaluation at many `w_skull` (a skull slider with the FSTT fixed).
#[derive(Clone, Debug, PartialEq)]
pub struct FsttCache {
    /// The FSTT weights the cache was built for (`r_fstt`).
    pub w_fstt: Vec<f64>,
    /// `M ×_fstt w_fstt`: `d_vert × r_skull`, row-major (`v · r_skull + s`), f32.
    pub contracted: Vec<f32>,
}

impl MultilinearModel {
    /// Eq. 5: `X̄ + M ×_skull w_skull ×_fstt w_fstt` (`d_vert` values, skin first, mm).
    ///
    /// # Panics
    /// If the weight vectors are not `r_skull` / `r_fstt` long.
    #[track_caller]
    pub fn evaluate(&self, w_skull: &[f64], w_fstt: &[f64]) -> Vec<f32> {
        self.evaluate_rows(0..self.d_vert(), w_skull, w_fstt)
    }

    /// Eq. 5 on the coordinates `rows` only (e.g. the skull after a fit has the skin).
    ///
    /// # Panics
    /// If the weight vectors are not `r_skull` / `r_fstt` long or `rows` exceeds `d_vert`.
    #[track_caller]
    pub fn evaluate_rows(
        &self,
        rows: std::ops::Range<usize>,
        w_skull: &[f64],
        w_fstt: &[f64],
    ) -> Vec<f32> {
        self.check_weights(w_skull, w_fstt);
        assert!(rows.end <= self.d_vert(), "rows within the model");
        let (core_rows, factored) = self.core_and_factored(rows);
        let mut out = self.evaluate_core_rows(core_rows, w_skull, w_fstt);
        if let Some((factor, factored)) = factored {
            out.extend(factor.evaluate(factored, &self.mean, w_skull, w_fstt));
        }
        out
    }

    /// Eq. 5 on `rows` from the core.
    fn evaluate_core_rows(
        &self,
        rows: std::ops::Range<usize>,
        w_skull: &[f64],
        w_fstt: &[f64],
    ) -> Vec<f32> {
        let outer: Vec<f32> = w_skull
            .iter()
            .flat_map(|&s| w_fstt.iter().map(move |&f| (s * f) as f32))
            .collect();
        let slab = self.r_skull * self.r_fstt;
        let arch = pulp::Arch::new();
        let mut out = vec![0.0f32; rows.len()];
        out.par_chunks_mut(COORDS_PER_TASK)
            .enumerate()
            .for_each(|(task, chunk)| {
                let v0 = rows.start + task * COORDS_PER_TASK;
                let len = chunk.len();
                arch.dispatch(SlabDots {
                    out: chunk,
                    mean: &self.mean[v0..v0 + len],
                    core: &self.core[v0 * slab..(v0 + len) * slab],
                    outer: &outer,
                });
            });
        out
    }

    /// Eq. 5 as a plain triple loop (`v`, `s`, `f`), single-threaded: the reference the fast
    /// version is tested and benchmarked against.
    #[track_caller]
    pub fn evaluate_naive(&self, w_skull: &[f64], w_fstt: &[f64]) -> Vec<f32> {
        self.check_weights(w_skull, w_fstt);
        let (rs, rf) = (self.r_skull, self.r_fstt);
        let mut out = Vec::with_capacity(self.d_vert());
        for v in 0..self.d_vert() {
            let mut sum = 0.0f64;
            for (s, &ws) in w_skull.iter().enumerate() {
                for (f, &wf) in w_fstt.iter().enumerate() {
                    sum += self.core[(v * rs + s) * rf + f] as f64 * ws * wf;
                }
            }
            out.push((self.mean[v] as f64 + sum) as f32);
        }
        out
    }

    /// `A(w_fstt) = M ×_fstt w_fstt`: `d_vert × r_skull`, row-major (`v · r_skull + s`). With it
    /// Eq. 5 is linear in `w_skull`: `X = X̄ + A w_skull` (what fitting for `w_skull` uses).
    ///
    /// # Panics
    /// If `w_fstt` is not `r_fstt` long.
    #[track_caller]
    pub fn contract_fstt(&self, w_fstt: &[f64]) -> Vec<f32> {
        assert_eq!(
            w_fstt.len(),
            self.r_fstt,
            "one FSTT weight per retained mode"
        );
        let (rs, rf) = (self.r_skull, self.r_fstt);
        let (core_rows, factored) = self.core_and_factored(0..self.d_vert());
        let mut out = vec![0.0f32; core_rows.len() * rs];
        out.par_chunks_mut(COORDS_PER_TASK * rs)
            .zip(self.core[..core_rows.end * rs * rf].par_chunks(COORDS_PER_TASK * rs * rf))
            .for_each(|(out, core)| {
                for (o, row) in out.iter_mut().zip(core.chunks_exact(rf)) {
                    *o = dot(row, w_fstt) as f32;
                }
            });
        if let Some((factor, factored)) = factored {
            let zeros = vec![0.0; rs];
            let (a, _) = factor.contract_both(factored, w_fstt, &zeros);
            out.extend(a.iter().map(|&x| x as f32));
        }
        out
    }

    /// `rows` split into the part read from the core and, when it is not empty, the part read
    /// from the skull factor.
    fn core_and_factored(
        &self,
        rows: std::ops::Range<usize>,
    ) -> (
        std::ops::Range<usize>,
        Option<(&SkullFactor, std::ops::Range<usize>)>,
    ) {
        match &self.skull_factor {
            Some(factor) => {
                let factored = factor.part(&rows);
                let core = rows.start..factored.start;
                (core, (!factored.is_empty()).then_some((factor, factored)))
            }
            None => (rows, None),
        }
    }

    /// `B(w_skull) = M ×_skull w_skull`: `d_vert × r_fstt`, row-major (`v · r_fstt + f`);
    /// `X = X̄ + B w_fstt`.
    ///
    /// # Panics
    /// If `w_skull` is not `r_skull` long.
    #[track_caller]
    pub fn contract_skull(&self, w_skull: &[f64]) -> Vec<f32> {
        assert_eq!(
            w_skull.len(),
            self.r_skull,
            "one skull weight per retained mode"
        );
        let (rs, rf) = (self.r_skull, self.r_fstt);
        let (core_rows, factored) = self.core_and_factored(0..self.d_vert());
        let mut out = vec![0.0f32; core_rows.len() * rf];
        out.par_chunks_mut(COORDS_PER_TASK * rf)
            .zip(self.core[..core_rows.end * rs * rf].par_chunks(COORDS_PER_TASK * rs * rf))
            .for_each(|(out, core)| {
                let mut acc = vec![0.0f64; rf];
                for (row_out, slab) in out.chunks_exact_mut(rf).zip(core.chunks_exact(rs * rf)) {
                    acc.iter_mut().for_each(|a| *a = 0.0);
                    for (row, &w) in slab.chunks_exact(rf).zip(w_skull) {
                        acc.iter_mut()
                            .zip(row)
                            .for_each(|(a, &c)| *a += w * c as f64);
                    }
                    row_out
                        .iter_mut()
                        .zip(&acc)
                        .for_each(|(o, &a)| *o = a as f32);
                }
            });
        if let Some((factor, factored)) = factored {
            let zeros = vec![0.0; rf];
            let (_, b) = factor.contract_both(factored, &zeros, w_skull);
            out.extend(b.iter().map(|&x| x as f32));
        }
        out
    }

    /// Both partial contractions on the core rows `rows` in one pass (what fitting uses: the
    /// core is read once for both): `A = M ×_fstt u` (`rows.len() × r_skull`) and
    /// `B = M ×_skull v` (`rows.len() × r_fstt`), row-major, summed in f64 (the fit's
    /// near-null directions need more than f32 sums; the pass is bound by reading the core).
    ///
    /// # Panics
    /// If `u` is not `r_fstt` or `v` not `r_skull` long, or `rows` exceeds `d_vert`.
    #[track_caller]
    pub fn contract_both_rows(
        &self,
        rows: std::ops::Range<usize>,
        u_fstt: &[f64],
        v_skull: &[f64],
    ) -> (Vec<f64>, Vec<f64>) {
        self.check_weights(v_skull, u_fstt);
        assert!(rows.end <= self.d_vert(), "rows within the model");
        let (core_rows, factored) = self.core_and_factored(rows);
        let (mut a, mut b) = self.contract_both_core_rows(core_rows, u_fstt, v_skull);
        if let Some((factor, factored)) = factored {
            let (fa, fb) = factor.contract_both(factored, u_fstt, v_skull);
            a.extend(fa);
            b.extend(fb);
        }
        (a, b)
    }

    /// [`Self::contract_both_rows`] on the three rows of each of `vertices` (model vertices,
    /// skin then skull, any order): `3 · vertices.len()` rows of `A` and `B`, in that order. What
    /// a fit on a vertex subset reads, without a copy of the core.
    ///
    /// # Panics
    /// As [`Self::contract_both_rows`], or if a vertex is out of range.
    #[track_caller]
    pub fn contract_both_vertices(
        &self,
        vertices: &[usize],
        u_fstt: &[f64],
        v_skull: &[f64],
    ) -> (Vec<f64>, Vec<f64>) {
        self.check_weights(v_skull, u_fstt);
        let n = self.n_skin + self.n_skull;
        assert!(vertices.iter().all(|&v| v < n), "vertex out of range");
        let (rs, rf) = (self.r_skull, self.r_fstt);
        let (mut a, mut b) = (
            vec![0.0; 3 * vertices.len() * rs],
            vec![0.0; 3 * vertices.len() * rf],
        );
        if rs == 0 || rf == 0 {
            return (a, b);
        }
        let arch = pulp::Arch::new();
        const VERTICES_PER_TASK: usize = 96;
        a.par_chunks_mut(VERTICES_PER_TASK * 3 * rs)
            .zip(b.par_chunks_mut(VERTICES_PER_TASK * 3 * rf))
            .zip(vertices.par_chunks(VERTICES_PER_TASK))
            .for_each(|((a, b), vertices)| {
                for ((a, b), &v) in a
                    .chunks_exact_mut(3 * rs)
                    .zip(b.chunks_exact_mut(3 * rf))
                    .zip(vertices)
                {
                    let rows = 3 * v..3 * v + 3;
                    match &self.skull_factor {
                        Some(factor) if rows.start >= factor.first_row => {
                            factor.contract_both_into(rows, u_fstt, v_skull, a, b);
                        }
                        _ => arch.dispatch(SlabBoth {
                            a,
                            b,
                            core: &self.core[rows.start * rs * rf..rows.end * rs * rf],
                            u: u_fstt,
                            v: v_skull,
                        }),
                    }
                }
            });
        (a, b)
    }

    /// [`Self::contract_both_rows`] from the core.
    fn contract_both_core_rows(
        &self,
        rows: std::ops::Range<usize>,
        u_fstt: &[f64],
        v_skull: &[f64],
    ) -> (Vec<f64>, Vec<f64>) {
        let (rs, rf) = (self.r_skull, self.r_fstt);
        let n = rows.len();
        let (mut a, mut b) = (vec![0.0; n * rs], vec![0.0; n * rf]);
        if rs == 0 || rf == 0 {
            return (a, b);
        }
        let core = &self.core[rows.start * rs * rf..rows.end * rs * rf];
        let arch = pulp::Arch::new();
        const ROWS_PER_TASK: usize = 256;
        a.par_chunks_mut(ROWS_PER_TASK * rs)
            .zip(b.par_chunks_mut(ROWS_PER_TASK * rf))
            .zip(core.par_chunks(ROWS_PER_TASK * rs * rf))
            .for_each(|((a, b), core)| {
                arch.dispatch(SlabBoth {
                    a,
                    b,
                    core,
                    u: u_fstt,
                    v: v_skull,
                });
            });
        (a, b)
    }

    /// Precomputes `B(w_skull)` for [`Self::evaluate_with_skull_cache`].
    ///
    /// # Panics
    /// If `w_skull` is not `r_skull` long.
    #[track_caller]
    pub fn skull_cache(&self, w_skull: &[f64]) -> SkullCache {
        SkullCache {
            w_skull: w_skull.to_vec(),
            contracted: self.contract_skull(w_skull),
        }
    }

    /// Eq. 5 from a [`SkullCache`]: `X̄ + B(w_skull) w_fstt` (`d_vert · r_fstt` work instead of
    /// `d_vert · r_skull · r_fstt`). Equals [`Self::evaluate`] up to the f32 rounding of `B`.
    ///
    /// # Panics
    /// If `w_fstt` is not `r_fstt` long or the cache was built for another model size.
    #[track_caller]
    pub fn evaluate_with_skull_cache(&self, cache: &SkullCache, w_fstt: &[f64]) -> Vec<f32> {
        assert_eq!(
            w_fstt.len(),
            self.r_fstt,
            "one FSTT weight per retained mode"
        );
        self.mean_plus_product(&cache.contracted, w_fstt)
    }

    /// Precomputes `A(w_fstt)` for [`Self::evaluate_with_fstt_cache`].
    ///
    /// # Panics
    /// If `w_fstt` is not `r_fstt` long.
    #[track_caller]
    pub fn fstt_cache(&self, w_fstt: &[f64]) -> FsttCache {
        FsttCache {
            w_fstt: w_fstt.to_vec(),
            contracted: self.contract_fstt(w_fstt),
        }
    }

    /// Eq. 5 from an [`FsttCache`]: `X̄ + A(w_fstt) w_skull` (`d_vert · r_skull` work). Equals
    /// [`Self::evaluate`] up to the f32 rounding of `A`.
    ///
    /// # Panics
    /// If `w_skull` is not `r_skull` long or the cache was built for another model size.
    #[track_caller]
    pub fn evaluate_with_fstt_cache(&self, cache: &FsttCache, w_skull: &[f64]) -> Vec<f32> {
        assert_eq!(
            w_skull.len(),
            self.r_skull,
            "one skull weight per retained mode"
        );
        self.mean_plus_product(&cache.contracted, w_skull)
    }

    /// `X̄ + C w` for a partial contraction `C` (`d_vert × w.len()`, row-major, f32).
    ///
    /// # Panics
    /// If `C` is not `d_vert × w.len()` (a cache of another model).
    #[track_caller]
    fn mean_plus_product(&self, contracted: &[f32], w: &[f64]) -> Vec<f32> {
        let r = w.len();
        assert_eq!(contracted.len(), self.d_vert() * r, "a cache of this model");
        let mut out = vec![0.0f32; self.d_vert()];
        if r == 0 {
            out.copy_from_slice(&self.mean);
            return out;
        }
        out.par_chunks_mut(COORDS_PER_TASK)
            .zip(self.mean.par_chunks(COORDS_PER_TASK))
            .zip(contracted.par_chunks(COORDS_PER_TASK * r))
            .for_each(|((out, mean), contracted)| {
                for ((x, &m), row) in out.iter_mut().zip(mean).zip(contracted.chunks_exact(r)) {
                    *x = (m as f64 + dot(row, w)) as f32;
                }
            });
        out
    }

    #[track_caller]
    fn check_weights(&self, w_skull: &[f64], w_fstt: &[f64]) {
        assert_eq!(
            w_skull.len(),
            self.r_skull,
            "one skull weight per retained mode"
        );
        assert_eq!(
            w_fstt.len(),
            self.r_fstt,
            "one FSTT weight per retained mode"
        );
    }
}
