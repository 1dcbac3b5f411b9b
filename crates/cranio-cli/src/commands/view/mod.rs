//! `cranio view --model MODEL [--reconstruction DIR [--scan F]] [--max-upload MB] [--port P]
//! [--host H] [--open]`: a local web
//! viewer of the model (issue #31).
//!
//! One page (`page.html`, `viewer.css`, `viewer.js`, `reconstruction.js`: plain HTML/CSS/JavaScript with WebGL2,
//! embedded with `include_str!`, no external resource) and a small JSON/binary API served by
//! axum on a tokio runtime:
//! - `guard.rs`: the random session token every `/api/` call carries, and the Host and Origin
//!   checks that keep other sites (and DNS rebinding) out;
//! - `evaluator.rs`: Eq. 5 at the page's σ coordinates with the partial contraction cached, so
//!   a move of FSTT sliders alone costs one `d_vert × r_fstt` product and one of skull sliders
//!   alone one `d_vert × r_skull` product, and its derivative along one slider (the page shows
//!   that slider's further moves as `X + t·D` itself);
//! - `reconstruction.rs`: a reconstruction folder (estimate, variants, input scan, figures);
//! - `fit.rs`: a scan uploaded by the page, fitted with the model, its states streamed back;
//! - `weight.rs`: the §6.3 weight change of a reconstruction's face scan;
//! - `api.rs`: the routes; a bad request is a 4xx whose body is a one-line reason.
//!
//! The server binds to 127.0.0.1 unless `--host` names another address (then it warns), prints
//! the page's URL (with the token) on stdout and serves until interrupted.

mod api;
mod evaluator;
mod fit;
mod guard;
mod reconstruction;
mod weight;

use anyhow::{Context, Result};
use cranio::model::CranioModel;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Args, Debug)]
pub struct ViewArgs {
    /// Model: a `.cranio` file or a folder in the authors' published format.
    #[arg(long)]
    pub model: PathBuf,
    /// A reconstruction folder (from skull-from-face / face-from-skull) to show: input scan,
    /// estimate, FSTT variants, fit and report figures.
    #[arg(long)]
    pub reconstruction: Option<PathBuf>,
    /// The input scan to show with `--reconstruction` (default: the one its params.json names).
    #[arg(long, requires = "reconstruction")]
    pub scan: Option<PathBuf>,
    /// The largest scan the page may upload for a fit, in MB.
    #[arg(long, default_value_t = 200)]
    pub max_upload: usize,
    /// TCP port (0: any free port; the URL printed says which).
    #[arg(long, default_value_t = 8137)]
    pub port: u16,
    /// Address to listen on. Anything but a loopback address exposes the viewer to the network.
    #[arg(long, default_value_t = IpAddr::V4(Ipv4Addr::LOCALHOST))]
    pub host: IpAddr,
    /// Open the page in the default browser.
    #[arg(long)]
    pub open: bool,
}

pub fn run(args: &ViewArgs) -> Result<()> {
    let model = CranioModel::load(&args.model)?;
    let reconstruction = args
        .reconstruction
        .as_deref()
        .map(|folder| reconstruction::Reconstruction::load(folder, args.scan.as_deref()))
        .transpose()?;
    if !args.host.is_loopback() {
        eprintln!(
            "warning: listening on {}: anyone who can reach this address and learns the URL's \
             token can use the viewer",
            args.host
        );
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the server's runtime")?;
    runtime.block_on(serve(args, model, reconstruction))
}

async fn serve(
    args: &ViewArgs,
    model: CranioModel,
    reconstruction: Option<reconstruction::Reconstruction>,
) -> Result<()> {
    let address = SocketAddr::new(args.host, args.port);
    let listener = tokio::net::TcpListener::bind(address)
        .await
        .with_context(|| format!("{address}: cannot listen"))?;
    let bound = listener.local_addr().context("the listening address")?;
    let guard = guard::Guard::new(bound)?;
    let url = format!("http://{}/?token={}", guard.authority(), guard.token());
    let state = Arc::new(api::AppState::new(
        model,
        args.model.display().to_string(),
        reconstruction,
        args.max_upload.saturating_mul(1 << 20),
    ));
    let app = api::router(state, Arc::new(guard));
    println!("cranio view: {url}");
    println!("(Ctrl-C stops the server)");
    if args.open {
        open_browser(&url);
    }
    axum::serve(listener, app)
        .with_graceful_shutdown(async {
            let _ = tokio::signal::ctrl_c().await;
        })
        .await
        .context("serving")?;
    Ok(())
}

/// Starts the desktop's URL opener (`xdg-open`, `open` on macOS, `start` on Windows); a failure
/// is a warning (the URL is printed anyway).
fn open_browser(url: &str) {
    let mut command = if cfg!(target_os = "macos") {
        std::process::Command::new("open")
    } else if cfg!(windows) {
        let mut c = std::process::Command::new("cmd");
        c.args(["/C", "start", ""]);
        c
    } else {
        std::process::Command::new("xdg-open")
    };
    if let Err(error) = command.arg(url).spawn() {
        eprintln!("warning: cannot open a browser ({error}); open the URL above");
    }
}
