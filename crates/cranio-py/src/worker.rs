//! Long work off the Python thread: the work runs on a worker thread while the calling thread,
//! with the GIL released between polls, forwards progress to a Python callback and checks for
//! signals (Ctrl-C). A KeyboardInterrupt sets the work's cancel flag and returns once the worker
//! has stopped at its next cancellation point and been joined: no thread outlives the call.

use cranio::fit::CancelFlag;
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::thread::JoinHandle;
use std::time::Duration;

/// The worker thread's name (`/proc/self/task/*/comm` on Linux; the tests look for it).
pub const WORKER_NAME: &str = "cranio-worker";

/// How often the calling thread wakes to check signals.
const POLL: Duration = Duration::from_millis(20);

enum Message<S, R> {
    Progress(S),
    Done(R),
}

/// A receiver handed back with what it received.
type Polled<S, R> = (
    Receiver<Message<S, R>>,
    Result<Message<S, R>, RecvTimeoutError>,
);

/// Receives the next message, waiting at most [`POLL`] with the GIL released. The receiver moves
/// into the released section and back (it is `Send`, not `Sync`).
fn poll<S: Send, R: Send>(py: Python<'_>, rx: Receiver<Message<S, R>>) -> Polled<S, R> {
    py.detach(move || {
        let message = rx.recv_timeout(POLL);
        (rx, message)
    })
}

/// Waits, with the GIL released, until the worker has stopped, and joins it.
fn join<S: Send, R: Send>(py: Python<'_>, rx: Receiver<Message<S, R>>, worker: JoinHandle<()>) {
    py.detach(move || {
        // Progress sent after the interrupt is dropped; the channel closes when the worker ends.
        while rx.recv().is_ok() {}
        // A panic in the worker has nothing left to report once the call is interrupted.
        let _ = worker.join();
    });
}

/// Runs `work` on a worker thread and returns its result. `work` gets a function that sends a
/// progress value (callable from any thread); each one is handed to `on_progress` on the
/// calling thread (with the GIL). A signal (e.g. KeyboardInterrupt) or an error from
/// `on_progress` sets `cancel` and is returned once the worker has stopped and been joined (the
/// work stops at its next cancellation point); work without a cancel flag runs on to its end in
/// the background.
///
/// # Errors
/// The signal handler's or the callback's exception; `RuntimeError` if the worker thread cannot
/// start or stops without a result (a panic in the library, which is a bug).
pub fn run<S, R, W, P>(
    py: Python<'_>,
    cancel: Option<CancelFlag>,
    work: W,
    mut on_progress: P,
) -> PyResult<R>
where
    S: Send + 'static,
    R: Send + 'static,
    W: FnOnce(&(dyn Fn(S) + Sync)) -> R + Send + 'static,
    P: FnMut(S) -> PyResult<()>,
{
    let (tx, mut rx) = channel::<Message<S, R>>();
    let progress_tx = tx.clone();
    let worker = std::thread::Builder::new()
        .name(WORKER_NAME.into())
        .spawn(move || {
            let send = move |state: S| {
                // The caller may have returned (interrupted): nobody listens then.
                let _ = progress_tx.send(Message::Progress(state));
            };
            let result = work(&send);
            let _ = tx.send(Message::Done(result));
        })
        .map_err(|e| PyRuntimeError::new_err(format!("cannot start a worker thread: {e}")))?;
    loop {
        let (back, message) = poll(py, rx);
        rx = back;
        let outcome = match message {
            Ok(Message::Done(result)) => {
                join(py, rx, worker);
                return Ok(result);
            }
            Ok(Message::Progress(state)) => on_progress(state),
            Err(RecvTimeoutError::Timeout) => Ok(()),
            Err(RecvTimeoutError::Disconnected) => {
                join(py, rx, worker);
                return Err(PyRuntimeError::new_err(
                    "cranio: the worker stopped without a result (a bug: please report it)",
                ));
            }
        };
        if let Err(error) = outcome.and_then(|()| py.check_signals()) {
            if let Some(flag) = &cancel {
                flag.cancel();
                join(py, rx, worker);
            }
            return Err(error);
        }
    }
}
