//! Long work off the Python thread: the work runs on a worker thread while the calling thread,
//! with the GIL released between polls, forwards progress to a Python callback and checks for
//! signals (Ctrl-C), so that a KeyboardInterrupt returns control within one poll.

use cranio::fit::CancelFlag;
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// How often the calling thread wakes to check signals.
const POLL: Duration = Duration::from_millis(20);

/// After an interrupt, how long the call waits for cancelled work to stop before it returns (the
/// worker then finishes its current iteration alone).
const CANCEL_GRACE: Duration = Duration::from_millis(300);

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
fn poll<S: Send, R: Send>(
    py: Python<'_>,
    rx: Receiver<Message<S, R>>,
    wait: Duration,
) -> Polled<S, R> {
    py.detach(move || {
        let message = rx.recv_timeout(wait);
        (rx, message)
    })
}

/// Runs `work` on a worker thread and returns its result. `work` gets a function that sends a
/// progress value (callable from any thread); each one is handed to `on_progress` on the calling thread (with the GIL). A
/// signal (e.g. KeyboardInterrupt) or an error from `on_progress` sets `cancel` (when the work has
/// one), waits briefly for the work to stop and is returned; work without a cancel flag runs on
/// to its end in the background.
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
    std::thread::Builder::new()
        .name("cranio-worker".into())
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
        let (back, message) = poll(py, rx, POLL);
        rx = back;
        let outcome = match message {
            Ok(Message::Done(result)) => return Ok(result),
            Ok(Message::Progress(state)) => on_progress(state),
            Err(RecvTimeoutError::Timeout) => Ok(()),
            Err(RecvTimeoutError::Disconnected) => {
                return Err(PyRuntimeError::new_err(
                    "cranio: the worker stopped without a result (a bug: please report it)",
                ))
            }
        };
        if let Err(error) = outcome.and_then(|()| py.check_signals()) {
            if let Some(flag) = &cancel {
                flag.cancel();
                let deadline = Instant::now() + CANCEL_GRACE;
                while let Some(wait) = deadline.checked_duration_since(Instant::now()) {
                    let (back, message) = poll(py, rx, wait.min(POLL));
                    rx = back;
                    if matches!(
                        message,
                        Ok(Message::Done(_)) | Err(RecvTimeoutError::Disconnected)
                    ) {
                        break;
                    }
                }
            }
            return Err(error);
        }
    }
}
