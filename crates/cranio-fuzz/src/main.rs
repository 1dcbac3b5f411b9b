//! `cranio-fuzz TARGET|all --minutes N [--seeds DIR]… [--seeds-unsaved DIR]… [--seed S]
//! [--no-save]`
//!
//! Mutation fuzzing of one reader (see the library docs for targets and mutations). A
//! supervisor runs a worker process that loops: pick a corpus input, mutate it, write it to
//! `current` (so that a process that dies leaves it behind), run the reader. A crash is a panic
//! (caught), a run longer than [`TIME_LIMIT`] (one second), or more than 1 GB allocated during
//! the run (a counting global allocator; a request beyond 1.5 GB is refused, which aborts the
//! worker) or a worker that dies (abort, stack overflow, a run stuck for [`KILL_AFTER`]): the
//! supervisor saves `current` and starts a new worker. Inputs with an outcome (`ok` or an error
//! message class) not seen before join the corpus; a smaller input of a known class replaces the
//! one found earlier.
//!
//! Seeds: [`cranio_fuzz::seeds::generated`], the saved corpus in
//! `crates/cranio/tests/fixtures/fuzz/<target>/`, and `--seeds` folders; inputs grown from
//! `--seeds-unsaved` folders (data that may not be committed) are run but never saved. At the
//! end the corpus (≤ 16 KiB per input, ≤ 120 inputs and 160 KiB per target, smallest first) and
//! every crash input are saved there, and one line per target reports minutes, executions,
//! corpus size and crashes. `CRANIO_FUZZ_VERBOSE=1` prints each new outcome class.

use cranio_fuzz::alloc::Counting;
use cranio_fuzz::{mutate, seeds, signature, Target};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// A run allocating more than this is a crash.
const ALLOCATION_LIMIT: usize = 1 << 30;
/// An allocation request that would take the live total beyond this is refused (aborts).
const HARD_LIMIT: usize = 3 << 29;
/// A run taking longer than this is a crash.
const TIME_LIMIT: Duration = Duration::from_secs(1);
/// A run taking longer than this is killed (the supervisor saves it).
const KILL_AFTER: Duration = Duration::from_secs(10);
/// Saved corpus bounds.
const SAVE_MAX_INPUT: usize = 16 << 10;
const SAVE_MAX_TOTAL: usize = 160 << 10;
const SAVE_MAX_FILES: usize = 120;
/// Outcome classes kept per target.
const MAX_CORPUS: usize = 400;

#[global_allocator]
static ALLOCATOR: Counting = Counting::new(HARD_LIMIT);

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = if args.first().map(String::as_str) == Some("--worker") {
        worker(&args[1..])
    } else {
        supervise(&args)
    };
    if let Err(message) = result {
        eprintln!("error: {message}");
        std::process::exit(1);
    }
}

/// Command-line options of the supervisor.
struct Options {
    targets: Vec<Target>,
    minutes: f64,
    seeds: Vec<PathBuf>,
    seeds_unsaved: Vec<PathBuf>,
    seed: u64,
    save: bool,
}

fn parse_options(args: &[String]) -> Result<Options, String> {
    let usage = "usage: cranio-fuzz TARGET|all --minutes N [--seeds DIR]... \
                 [--seeds-unsaved DIR]... [--seed S] [--no-save]";
    let mut options = Options {
        targets: Vec::new(),
        minutes: 1.0,
        seeds: Vec::new(),
        seeds_unsaved: Vec::new(),
        seed: 1,
        save: true,
    };
    let mut it = args.iter();
    while let Some(arg) = it.next() {
        let mut value = || {
            it.next()
                .cloned()
                .ok_or_else(|| format!("{arg} needs a value; {usage}"))
        };
        match arg.as_str() {
            "--minutes" => {
                options.minutes = value()?
                    .parse()
                    .map_err(|_| format!("--minutes: not a number; {usage}"))?
            }
            "--seeds" => options.seeds.push(value()?.into()),
            "--seeds-unsaved" => options.seeds_unsaved.push(value()?.into()),
            "--seed" => {
                options.seed = value()?
                    .parse()
                    .map_err(|_| format!("--seed: not a number; {usage}"))?
            }
            "--no-save" => options.save = false,
            "all" => options.targets.extend(Target::ALL),
            name => options.targets.push(Target::from_name(name).ok_or_else(|| {
                let names: Vec<&str> = Target::ALL.iter().map(|t| t.name()).collect();
                format!(
                    "unknown target {name:?} (one of {}, all); {usage}",
                    names.join(", ")
                )
            })?),
        }
    }
    if options.targets.is_empty() {
        return Err(usage.into());
    }
    Ok(options)
}

/// Per-target totals over the workers a supervisor ran.
#[derive(Default)]
struct Totals {
    executions: u64,
    corpus: usize,
    crashes: usize,
}

fn supervise(args: &[String]) -> Result<(), String> {
    let options = parse_options(args)?;
    println!("target           minutes  executions  corpus  crashes");
    for &target in &options.targets {
        let started = Instant::now();
        let totals = fuzz_target(target, &options)?;
        println!(
            "{:<16} {:>7.1} {:>11} {:>7} {:>8}",
            target.name(),
            started.elapsed().as_secs_f64() / 60.0,
            totals.executions,
            totals.corpus,
            totals.crashes
        );
    }
    Ok(())
}

fn fuzz_target(target: Target, options: &Options) -> Result<Totals, String> {
    let state = std::env::temp_dir().join(format!(
        "cranio-fuzz-{}-{}",
        std::process::id(),
        target.name()
    ));
    let _ = std::fs::remove_dir_all(&state);
    for sub in ["seeds", "corpus", "crashes", "scratch"] {
        std::fs::create_dir_all(state.join(sub))
            .map_err(|e| format!("{}: {e}", state.display()))?;
    }
    let fixtures = cranio_fuzz::fixture_root().join(target.name());
    let mut seed_inputs: Vec<(Vec<u8>, bool)> = seeds::generated(target, &state.join("scratch"))
        .into_iter()
        .map(|s| (s, true))
        .collect();
    for dir in [fixtures.join("corpus"), fixtures.join("crashes")] {
        seed_inputs.extend(read_inputs(&dir).into_iter().map(|s| (s, true)));
    }
    for dir in &options.seeds {
        seed_inputs.extend(
            seeds::from_folder(target, dir)
                .into_iter()
                .map(|s| (s, true)),
        );
    }
    for dir in &options.seeds_unsaved {
        seed_inputs.extend(
            seeds::from_folder(target, dir)
                .into_iter()
                .map(|s| (s, false)),
        );
    }
    if seed_inputs.is_empty() {
        return Err(format!("{}: no seeds (pass --seeds DIR)", target.name()));
    }
    for (bytes, savable) in &seed_inputs {
        write_input(&state.join("seeds"), bytes, *savable);
    }
    let until = unix_ms() + (options.minutes * 60_000.0) as u64;
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut totals = Totals::default();
    let mut restart = 0u64;
    while unix_ms() < until {
        let status = std::process::Command::new(&exe)
            .arg("--worker")
            .arg(target.name())
            .arg(&state)
            .arg(until.to_string())
            .arg((options.seed.wrapping_mul(1_000_003) + restart).to_string())
            .status()
            .map_err(|e| format!("starting a worker: {e}"))?;
        totals.executions += read_count(&state.join("executions"));
        restart += 1;
        if !status.success() {
            let current = std::fs::read(state.join("current")).unwrap_or_default();
            let name = write_input(&state.join("crashes"), &current, true);
            eprintln!(
                "{}: worker died ({status}); input saved as {name}",
                target.name()
            );
        }
    }
    totals.crashes = read_inputs(&state.join("crashes")).len();
    let corpus = read_named(&state.join("corpus"));
    let seeds_saved = read_named(&state.join("seeds"));
    totals.corpus = corpus.len() + seeds_saved.len();
    if options.save {
        save(
            &fixtures,
            &state,
            seeds_saved.into_iter().chain(corpus).collect(),
        )?;
    }
    let _ = std::fs::remove_dir_all(&state);
    Ok(totals)
}

/// Writes the savable corpus inputs (smallest first, within the bounds) into
/// `fixtures/corpus` (replacing it) and adds the crash inputs to `fixtures/crashes`.
fn save(fixtures: &Path, state: &Path, mut inputs: Vec<(String, Vec<u8>)>) -> Result<(), String> {
    let corpus = fixtures.join("corpus");
    let _ = std::fs::remove_dir_all(&corpus);
    std::fs::create_dir_all(&corpus).map_err(|e| format!("{}: {e}", corpus.display()))?;
    inputs.retain(|(name, bytes)| name.ends_with("-s") && bytes.len() <= SAVE_MAX_INPUT);
    inputs.sort_by_key(|(_, bytes)| bytes.len());
    let mut total = 0;
    for (_, bytes) in inputs.into_iter().take(SAVE_MAX_FILES) {
        total += bytes.len();
        if total > SAVE_MAX_TOTAL {
            break;
        }
        write_input(&corpus, &bytes, true);
    }
    let crashes = read_named(&state.join("crashes"));
    if !crashes.is_empty() {
        let dir = fixtures.join("crashes");
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        for (_, bytes) in crashes {
            write_input(&dir, &bytes, true);
        }
    }
    Ok(())
}

/// Writes `bytes` into `dir` under its content hash (`-s` savable, `-u` not); returns the name.
fn write_input(dir: &Path, bytes: &[u8], savable: bool) -> String {
    let name = format!("{:016x}-{}", fnv(bytes), if savable { "s" } else { "u" });
    std::fs::write(dir.join(&name), bytes).expect("the state folder is writable");
    name
}

fn read_named(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .filter_map(Result::ok)
        .filter_map(|e| {
            Some((
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).ok()?,
            ))
        })
        .collect();
    out.sort();
    out
}

fn read_inputs(dir: &Path) -> Vec<Vec<u8>> {
    read_named(dir)
        .into_iter()
        .map(|(_, bytes)| bytes)
        .collect()
}

fn read_count(path: &Path) -> u64 {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(0)
}

/// FNV-1a 64 of `bytes`.
fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

fn unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// Start of the current run (unix ms, 0 between runs), for the watchdog.
static RUN_STARTED: AtomicU64 = AtomicU64::new(0);

/// The worker: `--worker TARGET STATE UNTIL_MS SEED`.
fn worker(args: &[String]) -> Result<(), String> {
    let [target, state, until, seed] = args else {
        return Err("--worker TARGET STATE UNTIL_MS SEED".into());
    };
    let target = Target::from_name(target).ok_or("unknown target")?;
    let state = PathBuf::from(state);
    let until: u64 = until.parse().map_err(|_| "bad UNTIL_MS")?;
    let seed: u64 = seed.parse().map_err(|_| "bad SEED")?;
    let scratch = state.join("scratch");
    std::thread::spawn(|| loop {
        std::thread::sleep(Duration::from_millis(100));
        let started = RUN_STARTED.load(Ordering::Relaxed);
        if started != 0 && unix_ms().saturating_sub(started) > KILL_AFTER.as_millis() as u64 {
            eprintln!("a run took over {KILL_AFTER:?}: killed");
            std::process::abort();
        }
    });
    std::panic::set_hook(Box::new(|info| {
        let location = info
            .location()
            .map(|l| format!("{}:{}", l.file(), l.line()))
            .unwrap_or_default();
        if RUN_STARTED.load(Ordering::Relaxed) == 0 {
            eprintln!("the fuzzer itself panicked at {location}: {info}");
        }
        *PANIC_AT.lock().unwrap_or_else(|e| e.into_inner()) = location;
    }));
    let seeds = read_named(&state.join("seeds"));
    let mut found = read_named(&state.join("corpus"));
    let mut classes: HashMap<String, usize> = HashMap::new();
    let mut mutator = mutate::Mutator {
        rng: cranio::rng::Rng::new(seed),
        kind: target.kind(),
        dictionary: mutate::dictionary(target),
    };
    let current = std::fs::File::create(state.join("current")).map_err(|e| e.to_string())?;
    let mut executions = 0u64;
    let verbose = std::env::var_os("CRANIO_FUZZ_VERBOSE").is_some();
    let mut last_report = Instant::now();
    // The classes of the inputs found so far (a restarted worker re-runs them once).
    for (i, (_, bytes)) in found.iter().enumerate() {
        let outcome = target.run(bytes, &scratch);
        classes.insert(signature(&outcome, &scratch), i);
    }
    while unix_ms() < until {
        let pool = seeds.len() + found.len();
        let pick = |k: usize| {
            if k < seeds.len() {
                &seeds[k]
            } else {
                &found[k - seeds.len()]
            }
        };
        let (parent_name, parent) = pick(mutator.rng.below(pool));
        let (_, other) = pick(mutator.rng.below(pool));
        let savable = parent_name.ends_with("-s");
        let input = mutator.mutate(parent, other);
        record_current(&current, &input);
        let run = execute(target, &input, &scratch);
        executions += 1;
        if let Some(crash) = run.crash {
            let name = write_input(&state.join("crashes"), &input, true);
            eprintln!("{}: {crash}: saved as {name}", target.name());
        } else {
            let class = signature(&run.outcome, &scratch);
            match classes.get(&class) {
                None if found.len() < MAX_CORPUS => {
                    if verbose {
                        eprintln!("new class: {class}");
                    }
                    let name = write_input(&state.join("corpus"), &input, savable);
                    classes.insert(class, found.len());
                    found.push((name, input));
                }
                Some(&i)
                    if input.len() < found[i].1.len()
                        && (savable || !found[i].0.ends_with("-s")) =>
                {
                    let _ = std::fs::remove_file(state.join("corpus").join(&found[i].0));
                    let name = write_input(&state.join("corpus"), &input, savable);
                    found[i] = (name, input);
                }
                _ => {}
            }
        }
        if last_report.elapsed() > Duration::from_secs(1) {
            let _ = std::fs::write(state.join("executions"), executions.to_string());
            last_report = Instant::now();
        }
    }
    let _ = std::fs::write(state.join("executions"), executions.to_string());
    Ok(())
}

static PANIC_AT: std::sync::Mutex<String> = std::sync::Mutex::new(String::new());

/// What one run gave: the reader's outcome, or why it is a crash.
struct Run {
    outcome: Result<(), String>,
    crash: Option<String>,
}

fn execute(target: Target, input: &[u8], scratch: &Path) -> Run {
    let measure = ALLOCATOR.start();
    RUN_STARTED.store(unix_ms(), Ordering::Relaxed);
    let started = Instant::now();
    let result = std::panic::catch_unwind(|| target.run(input, scratch));
    let elapsed = started.elapsed();
    RUN_STARTED.store(0, Ordering::Relaxed);
    let allocated = ALLOCATOR.peak_since(measure);
    match result {
        Err(payload) => {
            let message = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            let at = PANIC_AT.lock().unwrap_or_else(|e| e.into_inner()).clone();
            Run {
                outcome: Ok(()),
                crash: Some(format!("panic at {at}: {message}")),
            }
        }
        Ok(outcome) if elapsed > TIME_LIMIT => Run {
            outcome,
            crash: Some(format!("slow run: {elapsed:?}")),
        },
        Ok(outcome) if allocated > ALLOCATION_LIMIT => Run {
            outcome,
            crash: Some(format!("allocated {} MB", allocated >> 20)),
        },
        Ok(outcome) => Run {
            outcome,
            crash: None,
        },
    }
}

/// Keeps `input` in the `current` file for the supervisor.
fn record_current(file: &std::fs::File, input: &[u8]) {
    use std::os::unix::fs::FileExt;
    let _ = file.set_len(input.len() as u64);
    let _ = file.write_all_at(input, 0);
}
