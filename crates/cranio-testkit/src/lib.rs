//! Helpers shared by cranio's tests and benchmarks (a dev-dependency only).
//!
//! - [`shared_data`]: the real meshes in `../shared/data` (never committed into the project), or
//!   `None` with a printed [`skip`] line so that a test can skip.
//! - [`skip`]: the one way a test reports that it did not run (`.ci/run` counts the lines and
//!   fails when a test skipped for want of data that CI has).
//! - [`median_seconds`] / [`Timing`]: wall-clock medians for benchmarks on a noisy 2-core machine.
//! - [`folder_entries`]: the names in a folder, to check what a run left behind.
//! - [`hostile_dicom`]: DICOM files that attack the parser (deep nesting, absurd lengths).

pub mod hostile_dicom;

use std::path::{Path, PathBuf};
use std::time::Instant;

/// The marker of a skip for want of data in a [`skip`] line; `.ci/run` fails on it when the
/// data folder exists.
pub const NO_SHARED_DATA: &str = "no shared data";

/// The folder of real test data: `$CRANIO_SHARED_DATA`, else `../shared/data` beside the
/// repository root.
pub fn shared_data_root() -> PathBuf {
    std::env::var_os("CRANIO_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| repository_root().join("../shared/data"))
}

/// The path to `relative` inside [`shared_data_root`], or `None` when it is absent, after a
/// [`skip`] line naming it (reason [`NO_SHARED_DATA`]), so tests skip visibly instead of failing
/// on machines without the data.
pub fn shared_data(relative: &str) -> Option<PathBuf> {
    let path = shared_data_root().join(relative);
    if path.exists() {
        Some(path)
    } else {
        skip(format_args!(
            "{NO_SHARED_DATA}: {} is absent (set CRANIO_SHARED_DATA or place ../shared/data)",
            path.display()
        ));
        None
    }
}

/// Reports that the current test does not run: prints `skipped: <test>: <reason>` (the test's
/// name is its thread's, as libtest names them). The caller then returns; the test counts as
/// passed, and `.ci/run` prints the number of skipped tests.
pub fn skip(reason: impl std::fmt::Display) {
    let thread = std::thread::current();
    let test = thread.name().unwrap_or("main");
    eprintln!("skipped: {test}: {reason}");
}

/// The workspace root (two levels above this crate's manifest).
pub fn repository_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Median and spread of repeated timings.
#[derive(Clone, Copy, Debug)]
pub struct Timing {
    pub median: f64,
    pub min: f64,
    pub max: f64,
    pub runs: usize,
}

impl Timing {
    /// The statistics of `times` (seconds; at least one).
    fn of(mut times: Vec<f64>) -> Self {
        times.sort_by(f64::total_cmp);
        let runs = times.len();
        Timing {
            median: times[runs / 2],
            min: times[0],
            max: times[runs - 1],
            runs,
        }
    }
}

impl std::fmt::Display for Timing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "median {} (min {}, max {}, {} runs)",
            format_seconds(self.median),
            format_seconds(self.min),
            format_seconds(self.max),
            self.runs
        )
    }
}

/// Runs `f` `runs` times (after one untimed warm-up run) and returns the timing statistics.
/// The result of each call is passed to `std::hint::black_box`.
pub fn median_seconds<T>(runs: usize, mut f: impl FnMut() -> T) -> Timing {
    assert!(runs > 0, "median_seconds needs at least one run");
    std::hint::black_box(f());
    let times: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            std::hint::black_box(f());
            start.elapsed().as_secs_f64()
        })
        .collect();
    Timing::of(times)
}

/// [`median_seconds`] of `variants` variants measured in turns (`run(k)` runs variant `k`):
/// after one untimed warm-up run of each, `runs` rounds each run every variant once, so that a
/// noisy machine's slow and fast phases fall on all of them alike (the ratios between them are
/// then fair). Returns one [`Timing`] per variant, in order.
pub fn interleaved_median_seconds(
    runs: usize,
    variants: usize,
    mut run: impl FnMut(usize),
) -> Vec<Timing> {
    assert!(
        runs > 0,
        "interleaved_median_seconds needs at least one run"
    );
    (0..variants).for_each(&mut run);
    let mut times = vec![Vec::with_capacity(runs); variants];
    for _ in 0..runs {
        for (k, times) in times.iter_mut().enumerate() {
            let start = Instant::now();
            run(k);
            times.push(start.elapsed().as_secs_f64());
        }
    }
    times.into_iter().map(Timing::of).collect()
}

/// `1.23 ms`, `4.56 s`, …
pub fn format_seconds(seconds: f64) -> String {
    if seconds >= 1.0 {
        format!("{seconds:.3} s")
    } else if seconds >= 1e-3 {
        format!("{:.3} ms", seconds * 1e3)
    } else {
        format!("{:.3} µs", seconds * 1e6)
    }
}

/// The names of the entries of `folder`, sorted.
///
/// # Panics
/// If the folder cannot be listed.
pub fn folder_entries(folder: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(folder)
        .expect("the folder can be listed")
        .map(|e| {
            e.expect("the folder can be listed")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    names.sort();
    names
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_sleeps_is_ordered() {
        let t = median_seconds(3, || {
            std::thread::sleep(std::time::Duration::from_millis(2))
        });
        assert!(t.min <= t.median && t.median <= t.max);
        assert!(t.min >= 0.002);
        assert_eq!(format_seconds(0.0015), "1.500 ms");
    }
}
