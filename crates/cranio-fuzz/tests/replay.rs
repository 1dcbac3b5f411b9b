//! Replays the saved fuzz corpus and every saved crash input
//! (`crates/cranio/tests/fixtures/fuzz/<target>/{corpus,crashes}/`) through the readers: no
//! panic, at most 1 GB allocated and at most 1 s per input (the bounds), and an error
//! is one line that names the file it was given; the seeds of `seeds::generated` read back.

use cranio_fuzz::alloc::Counting;
use cranio_fuzz::{fixture_root, Target};
use std::path::Path;
use std::time::{Duration, Instant};

#[global_allocator]
static ALLOCATOR: Counting = Counting::new(usize::MAX);

fn inputs(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .map(|e| {
            let path = e.expect("fixture folder is readable").path();
            let bytes = std::fs::read(&path).expect("fixture is readable");
            (path.display().to_string(), bytes)
        })
        .collect();
    out.sort();
    out
}

#[test]
fn every_saved_fuzz_input_is_refused_or_read_within_the_bounds() {
    let scratch = std::env::temp_dir().join(format!("cranio-fuzz-replay-{}", std::process::id()));
    let mut failures = Vec::new();
    let mut total = 0;
    for target in Target::ALL {
        let dir = fixture_root().join(target.name());
        let corpus = inputs(&dir.join("corpus"));
        assert!(
            !corpus.is_empty(),
            "{}: no saved corpus (run cranio-fuzz {})",
            dir.display(),
            target.name()
        );
        let scratch = scratch.join(target.name());
        std::fs::create_dir_all(&scratch).unwrap();
        for (path, bytes) in corpus.iter().chain(&inputs(&dir.join("crashes"))) {
            total += 1;
            let measure = ALLOCATOR.start();
            let started = Instant::now();
            let outcome = std::panic::catch_unwind(|| target.run(bytes, &scratch));
            let elapsed = started.elapsed();
            let allocated = ALLOCATOR.peak_since(measure);
            match outcome {
                Err(_) => failures.push(format!("{path}: panicked")),
                Ok(Err(message))
                    if message.lines().count() != 1
                        || !(message.starts_with("fuzz.")
                            || message.starts_with(&scratch.display().to_string())) =>
                {
                    failures.push(format!(
                        "{path}: error not one line naming the file: {message:?}"
                    ))
                }
                Ok(_) if elapsed > Duration::from_secs(1) => {
                    failures.push(format!("{path}: took {elapsed:?}"))
                }
                Ok(_) if allocated > 1 << 30 => {
                    failures.push(format!("{path}: allocated {} MB", allocated >> 20))
                }
                Ok(_) => {}
            }
        }
    }
    let _ = std::fs::remove_dir_all(&scratch);
    assert!(
        failures.is_empty(),
        "{} of {total} inputs:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// The seeds cranio's own writers make for each target (valid files of every encoding) read
/// back without an error: the corpus keeps small inputs, these keep the readers' valid paths.
#[test]
fn the_generated_seeds_read_back() {
    let scratch = std::env::temp_dir().join(format!("cranio-fuzz-seeds-{}", std::process::id()));
    for target in Target::ALL.into_iter().filter(|&t| t != Target::Dataset) {
        let scratch = scratch.join(target.name());
        let seeds = cranio_fuzz::seeds::generated(target, &scratch);
        assert!(!seeds.is_empty(), "{}: no generated seeds", target.name());
        for (i, seed) in seeds.iter().enumerate() {
            let outcome = target.run(seed, &scratch);
            assert_eq!(outcome, Ok(()), "{} seed {i}", target.name());
        }
    }
    let _ = std::fs::remove_dir_all(&scratch);
}
