//! `cranio` — the command-line tool of the cranio toolkit.
//!
//! One subcommand per pipeline step (see ARCHITECTURE.md and DESIGN.md "Command line"); each lives
//! in `commands/<name>.rs` as an `Args` struct and a `run` function. Every command prints a one-line
//! `error: <file>: <cause>` and exits non-zero on bad input, shows progress on stderr for long work,
//! and prints a JSON summary on stdout with `--json`. A panic (a bug) is reported as the one line
//! `error: internal error in <command>: <message> (please report)` with exit code 70.

mod commands;
mod report;

/// mimalloc instead of the system allocator: the fit and the registration allocate and free
/// buffers of tens of MB every iteration, which glibc returns to the kernel and gets back as
/// fresh, zeroed pages each time (docs/decisions.md D9; the fit bench,
/// `crates/cranio/benches/fit.rs`, uses the same allocator). The results do not depend on it.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use clap::{Parser, Subcommand};

/// Bidirectional craniofacial reconstruction: skull from face, face from skull.
#[derive(Parser, Debug)]
#[command(name = "cranio", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print vertex/face counts, bounding box, components, boundary loops, manifoldness of a mesh.
    Info(commands::info::InfoArgs),
    /// Convert a mesh between PLY, OBJ, OFF and STL (format from the file extensions).
    Convert(commands::convert::ConvertArgs),
    /// Write a synthetic dataset (template pair, CT pairs, face and skull scans, ground truth).
    Phantom(commands::phantom::PhantomArgs),
    /// Extract the skull and the outer skin from a head CT (NIfTI file or DICOM folder).
    Extract(commands::extract::ExtractArgs),
    /// A folder of head CTs → a dataset: one series per patient, skin and skull, quality checks.
    Dataset(commands::dataset::DatasetArgs),
    /// FSTT radii of a registered skull against the pair's skin (§4.2, Eq. 2).
    Fstt(commands::fstt::FsttArgs),
    /// FSTT offset surface of a skull with radii: sphere-mesh (Eq. 1) or union of spheres.
    Offset(commands::offset::OffsetArgs),
    /// Fit a template (skull or head) to a scan: alignment, similarity ICP, nonrigid deformation.
    Register(commands::register::RegisterArgs),
    /// Build a model from a dataset: registration, PCA, §5.1 training set, HOSVD, linear model.
    Build(commands::build::BuildArgs),
    /// The whole pipeline on a synthetic population (the built-in phantom, or one made on any
    /// template pair): population, model, both reconstructions, table.
    Demo(commands::demo::DemoArgs),
    /// Estimate the skull from a face scan (§5.3): skull.ply, skin.ply, params.json.
    SkullFromFace(commands::reconstruct::SkullFromFaceArgs),
    /// Estimate faces from a skull (§5.3, §6.1): skin.ply, FSTT variants, skull.ply, params.json.
    FaceFromSkull(commands::reconstruct::FaceFromSkullArgs),
    /// Simulate a weight change on a face scan (§6.3): the face moved by the model's displacement.
    Weight(commands::reconstruct::WeightArgs),
    /// k-fold cross-validation on a dataset's pairs: MLM vs LM vs mean, both directions.
    Evaluate(commands::evaluate::EvaluateArgs),
    /// Distance from an estimate to a reference surface: RMS, mean, p95, max; coloured mesh + PNG.
    Compare(commands::compare::CompareArgs),
    /// The model at given parameters (Eq. 5): skin and skull meshes and params.json.
    Instance(commands::instance::InstanceArgs),
    /// Render a mesh to a PNG: front and side views side by side, colours from the mesh.
    Render(commands::render::RenderArgs),
    /// Cephalometric landmarks and measurements of a reconstruction (or a skull in template
    /// topology): cephalometry.json, cephalometry.png.
    Cephalometry(commands::cephalometry::CephalometryArgs),
    /// Explore the model in the browser: a local server for one page (WebGL2) with sliders for
    /// the skull and FSTT parameters.
    View(commands::view::ViewArgs),
}

/// Restores the default SIGPIPE action so that `cranio info … | head` ends quietly instead of
/// panicking on a closed stdout (Rust ignores SIGPIPE by default).
#[cfg(unix)]
#[allow(unsafe_code)]
fn restore_sigpipe() {
    // SAFETY: called once at start-up, before any other thread exists; `signal` with SIG_DFL has no
    // other preconditions.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

#[cfg(not(unix))]
fn restore_sigpipe() {}

/// The exit code of a panic (`EX_SOFTWARE` of sysexits.h: an internal software error).
const PANIC_EXIT_CODE: u8 = 70;

/// The first panic's message and location, recorded by the panic hook for `main` to report.
static PANIC_MESSAGE: std::sync::Mutex<Option<String>> = std::sync::Mutex::new(None);

/// Replaces Rust's panic message with a record in [`PANIC_MESSAGE`]: `main` reports it as one
/// line once unwinding (which removes the temp files of unfinished writes) has reached it.
fn install_panic_hook() {
    std::panic::set_hook(Box::new(|info| {
        let payload = info.payload();
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".to_owned());
        let location = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        let line = format!("{message}{location}").replace(['\n', '\r'], " ");
        if let Ok(mut first) = PANIC_MESSAGE.lock() {
            first.get_or_insert(line);
        }
    }));
}

fn main() -> std::process::ExitCode {
    restore_sigpipe();
    let matches = <Cli as clap::CommandFactory>::command().get_matches();
    let cli =
        <Cli as clap::FromArgMatches>::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let name = matches.subcommand_name().unwrap_or("cranio").to_owned();
    install_panic_hook();
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(&cli.command))) {
        Ok(Ok(())) => std::process::ExitCode::SUCCESS,
        Ok(Err(error)) => {
            // One line: the contexts and causes joined by ": ".
            eprintln!("error: {error:#}");
            std::process::ExitCode::FAILURE
        }
        Err(_) => {
            let message = PANIC_MESSAGE
                .lock()
                .ok()
                .and_then(|mut m| m.take())
                .unwrap_or_else(|| "unknown panic".to_owned());
            eprintln!("error: internal error in {name}: {message} (please report)");
            std::process::ExitCode::from(PANIC_EXIT_CODE)
        }
    }
}

/// Runs one command.
fn run(command: &Command) -> anyhow::Result<()> {
    #[cfg(debug_assertions)]
    if std::env::var_os("CRANIO_TEST_PANIC").is_some() {
        // Debug builds only: lets the tests check the panic hook.
        panic!("CRANIO_TEST_PANIC is set");
    }
    match command {
        Command::Info(args) => commands::info::run(args),
        Command::Convert(args) => commands::convert::run(args),
        Command::Phantom(args) => commands::phantom::run(args),
        Command::Register(args) => commands::register::run(args),
        Command::Render(args) => commands::render::run(args),
        Command::Extract(args) => commands::extract::run(args),
        Command::Dataset(args) => commands::dataset::run(args),
        Command::Fstt(args) => commands::fstt::run(args),
        Command::Offset(args) => commands::offset::run(args),
        Command::Build(args) => commands::build::run(args),
        Command::Compare(args) => commands::compare::run(args),
        Command::Demo(args) => commands::demo::run(args),
        Command::SkullFromFace(args) => commands::reconstruct::run_skull_from_face(args),
        Command::FaceFromSkull(args) => commands::reconstruct::run_face_from_skull(args),
        Command::Weight(args) => commands::reconstruct::run_weight(args),
        Command::Evaluate(args) => commands::evaluate::run(args),
        Command::Instance(args) => commands::instance::run(args),
        Command::Cephalometry(args) => commands::cephalometry::run(args),
        Command::View(args) => commands::view::run(args),
    }
}
