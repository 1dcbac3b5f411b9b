//! Eq. 5, `X = X̄ + M ×_skull w_skull ×_fstt w_fstt`, at the paper's full model size
//! (281,088 coordinates × 64 skull × 32 FSTT modes, a 2.3 GB f32 core) and at the reduced public
//! model size (× 7 × 4): the fast streaming `evaluate` beside the plain triple loop
//! `evaluate_naive`, in the same run (DESIGN.md "Targets": ≤ 0.12 s (numpy/BLAS speed) for the
//! full model, task target ≤ 0.3 s; ≤ 5 ms reduced), plus the skull-cache path an FSTT slider
//! uses.
//!
//! `cargo bench -p cranio --bench eq5`

use cranio::multilinear::MultilinearModel;
use cranio::rng::Rng;
use cranio_testkit::{format_seconds, median_seconds, Timing};
use faer::Mat;
use rayon::prelude::*;

/// `3·(24,574 + 69,122)`: the Bielefeld skin and skull vertex counts.
const D_VERT: usize = 281_088;

/// A model with a random core in [−1, 1) (filled in parallel, one seeded stream per chunk).
fn random_model(r_skull: usize, r_fstt: usize, seed: u64) -> MultilinearModel {
    let base = Rng::new(seed);
    let slab = r_skull * r_fstt;
    let mut core = vec![0.0f32; D_VERT * slab];
    core.par_chunks_mut(1 << 20)
        .enumerate()
        .for_each(|(chunk, values)| {
            let mut rng = base.fork(chunk as u64);
            for v in values {
                *v = (rng.next_u64() >> 40) as f32 / (1u64 << 23) as f32 - 1.0;
            }
        });
    let mut rng = base.fork(u64::MAX);
    let mean = (0..D_VERT)
        .map(|_| rng.range(-100.0, 100.0) as f32)
        .collect();
    let u = |rows: usize, r: usize, rng: &mut Rng| Mat::from_fn(rows, r, |_, _| rng.normal());
    let (u_skull, u_fstt) = (u(64, r_skull, &mut rng), u(32, r_fstt, &mut rng));
    MultilinearModel::without_design(24_574, 69_122, mean, core, u_skull, u_fstt)
}

/// CPU seconds used so far by all threads of this process (Linux `/proc/self/task/*/schedstat`);
/// `None` elsewhere. On a loaded machine wall time includes waiting for a core.
fn process_cpu_seconds() -> Option<f64> {
    let mut total = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        total += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total as f64 * 1e-9)
}

/// Median CPU time of `runs` runs of `f`, and the wall time it implies on `threads` idle cores.
fn cpu_row<T>(label: &str, threads: usize, runs: usize, mut f: impl FnMut() -> T) {
    let mut times: Vec<f64> = Vec::new();
    for _ in 0..runs {
        let (Some(before), out, Some(after)) = (process_cpu_seconds(), f(), process_cpu_seconds())
        else {
            return;
        };
        std::hint::black_box(out);
        times.push(after - before);
    }
    times.sort_by(f64::total_cmp);
    let cpu = times[runs / 2];
    println!(
        "  {label:<44} CPU median {} → {} on {threads} idle core(s)",
        format_seconds(cpu),
        format_seconds(cpu / threads as f64)
    );
}

fn row(label: &str, t: Timing, baseline: Option<f64>) {
    let ratio = baseline.map_or(String::new(), |b| {
        format!("  ({:.1}× the fast one)", t.median / b)
    });
    println!("  {label:<44} {t}{ratio}");
}

fn bench(r_skull: usize, r_fstt: usize, target: f64, fast_runs: usize, naive_runs: usize) {
    let model = random_model(r_skull, r_fstt, 5);
    println!(
        "Eq. 5 at {D_VERT} × {r_skull} × {r_fstt} (core {:.2} GB f32), {} rayon threads",
        model.core.len() as f64 * 4e-9,
        rayon::current_num_threads()
    );
    let w_skull: Vec<f64> = (0..r_skull).map(|k| model.u_skull[(3, k)]).collect();
    let w_fstt: Vec<f64> = (0..r_fstt).map(|k| model.u_fstt[(5, k)]).collect();
    let fast = median_seconds(fast_runs, || model.evaluate(&w_skull, &w_fstt));
    row("evaluate (streaming, rayon)", fast, None);
    // The floor of any Eq. 5 evaluation: reading the core once (16-lane parallel f32 sum, no conversion).
    let floor = median_seconds(fast_runs, || {
        model
            .core
            .par_chunks(1 << 16)
            .map(|c| {
                let mut lanes = [0.0f32; 16];
                for x in c.chunks_exact(16) {
                    lanes.iter_mut().zip(x).for_each(|(l, &v)| *l += v);
                }
                lanes.iter().sum::<f32>()
            })
            .sum::<f32>()
    });
    row(
        "memory floor: parallel sum of the core",
        floor,
        Some(fast.median),
    );
    println!(
        "  → {:.1} GB/s read by the floor, {:.1} GB/s by evaluate",
        model.core.len() as f64 * 4e-9 / floor.median,
        model.core.len() as f64 * 4e-9 / fast.median
    );
    let naive = median_seconds(naive_runs, || model.evaluate_naive(&w_skull, &w_fstt));
    row(
        "evaluate_naive (triple loop, 1 thread)",
        naive,
        Some(fast.median),
    );
    let cache = model.skull_cache(&w_skull);
    let cached = median_seconds(fast_runs, || {
        model.evaluate_with_skull_cache(&cache, &w_fstt)
    });
    row(
        "evaluate_with_skull_cache (FSTT slider)",
        cached,
        Some(fast.median),
    );
    let build = median_seconds(fast_runs.min(5), || model.skull_cache(&w_skull));
    row("skull_cache build", build, Some(fast.median));
    let threads = rayon::current_num_threads();
    println!("  CPU time (the machine is shared; wall times above include waiting):");
    cpu_row("evaluate", threads, fast_runs, || {
        model.evaluate(&w_skull, &w_fstt)
    });
    cpu_row("evaluate_naive", 1, naive_runs, || {
        model.evaluate_naive(&w_skull, &w_fstt)
    });
    let (x, reference) = (
        model.evaluate(&w_skull, &w_fstt),
        model.evaluate_naive(&w_skull, &w_fstt),
    );
    let worst = x
        .iter()
        .zip(&reference)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    println!(
        "  fast vs naive: max |Δ| = {worst:.2e} mm; naive / fast = {:.1}×; target ≤ {}: {}",
        naive.median / fast.median,
        format_seconds(target),
        if fast.median <= target {
            "met"
        } else {
            "NOT met"
        }
    );
}

fn main() {
    bench(7, 4, 5e-3, 21, 5);
    bench(64, 32, 0.3, 7, 1);
}
