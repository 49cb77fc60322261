//! A long benchmark asked to stop (SIGTERM, as `pkill` sends at the end of a session, or SIGINT)
//! loses no step: the first signal sets a flag that each run in flight reads after every step
//! (`Checkpointing::stop`), so it writes a checkpoint of the step it is at and ends, and no
//! new run starts. A run inside a hypergradient finishes that step first (a minute at most at
//! the paper's sizes). A second signal, or [`GRACE`] after the first, ends the process at once:
//! for a part of the protocol with no run in flight (SAC training its behaviour), and as a
//! way out.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Once;
use std::time::Duration;

static REQUESTED: AtomicBool = AtomicBool::new(false);
static INSTALL: Once = Once::new();

/// How long after the first signal the process waits for its runs to checkpoint.
pub const GRACE: Duration = Duration::from_secs(180);

/// Whether a stop has been asked for.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::Relaxed)
}

/// Listen for the signals from now on (once per process; later calls do nothing).
pub fn stop_on_signal() {
    INSTALL.call_once(|| {
        #[cfg(unix)]
        std::thread::spawn(listen);
    });
}

#[cfg(unix)]
fn listen() {
    use tokio::signal::unix::{signal, SignalKind};
    let Ok(runtime) = tokio::runtime::Builder::new_current_thread().enable_all().build() else {
        return;
    };
    runtime.block_on(async {
        let (Ok(mut term), Ok(mut interrupt)) = (signal(SignalKind::terminate()), signal(SignalKind::interrupt()))
        else {
            return;
        };
        tokio::select! {
            _ = term.recv() => {}
            _ = interrupt.recv() => {}
        }
        REQUESTED.store(true, Ordering::Relaxed);
        eprintln!(
            "stopping: each run in flight writes a checkpoint after its current step, then the \
             benchmark ends (signal again to end at once; it ends anyway in {} s)",
            GRACE.as_secs()
        );
        tokio::select! {
            _ = term.recv() => {}
            _ = interrupt.recv() => {}
            _ = tokio::time::sleep(GRACE) => {}
        }
        std::process::exit(143);
    });
}
