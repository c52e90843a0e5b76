//! Ctrl-C (SIGINT) and SIGTERM (what a batch system sends at a job's time limit).
//!
//! The command line installs a handler ([`install`]) that only counts the signals; a watcher
//! thread acts on them. The command under way states what an interruption keeps
//! ([`plan`]): one that stops by itself at a safe point (a hazard ensemble finishes the
//! members under way and writes its checkpoint) is told through [`requested`] and says so;
//! any other, or a second interruption, exits at once with status 130, saying what was kept
//! and how to carry on, after removing its output folders' locks.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The exit status of a command stopped by an interruption (128 + SIGINT, as shells use).
pub const EXIT_STATUS: u8 = 130;

static SIGNALS: AtomicUsize = AtomicUsize::new(0);

/// What the command under way keeps when interrupted.
struct Plan {
    /// Said at the first interruption by a command that then stops by itself; None: the
    /// command exits at once.
    stopping: Option<String>,
    /// What is kept, and how to carry on, when it exits at once.
    kept: Box<dyn Fn() -> String + Send>,
}

static PLAN: Mutex<Option<Plan>> = Mutex::new(None);

/// Whether an interruption was asked for.
pub fn requested() -> bool {
    SIGNALS.load(Ordering::SeqCst) > 0
}

/// The error of a command that stopped at an interruption; its message says what was kept
/// and how to carry on. The command line exits with [`EXIT_STATUS`].
#[derive(Debug, thiserror::Error)]
#[error("interrupted: {0}")]
pub struct Interrupted(pub String);

/// Keeps a [`plan`] in force; the default returns when dropped.
#[must_use]
pub struct PlanGuard(());

impl Drop for PlanGuard {
    fn drop(&mut self) {
        if let Ok(mut p) = PLAN.lock() {
            *p = None;
        }
    }
}

/// States what an interruption keeps while the guard lives: `stopping` (None: exit at once)
/// is said at the first one by a command that polls [`requested`] and stops by itself;
/// `kept` when it exits at once (a command without a plan keeps no complete result).
pub fn plan(stopping: Option<String>, kept: impl Fn() -> String + Send + 'static) -> PlanGuard {
    if let Ok(mut p) = PLAN.lock() {
        *p = Some(Plan {
            stopping,
            kept: Box::new(kept),
        });
    }
    PlanGuard(())
}

/// Asks the command under way to stop, as a signal would, for a library caller that catches
/// the interruption itself (the Python package, on Python's KeyboardInterrupt). Without
/// [`install`]'s watcher, only a command that polls [`requested`] acts on it.
pub fn request() {
    SIGNALS.fetch_add(1, Ordering::SeqCst);
}

/// Forgets an interruption once its command has returned, so that the library caller's next
/// command starts afresh.
pub fn clear() {
    SIGNALS.store(0, Ordering::SeqCst);
}

#[cfg(unix)]
extern "C" fn on_signal(_: libc::c_int) {
    // Only an atomic add: all a signal handler may safely do; the watcher does the rest.
    SIGNALS.fetch_add(1, Ordering::SeqCst);
}

/// Installs the handler of SIGINT and SIGTERM and starts the watcher (once, from the
/// command line; a library caller keeps the default: the process ends).
pub fn install() {
    #[cfg(unix)]
    {
        let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        // SAFETY: `on_signal` is async-signal-safe (one atomic add) and lives as long as the
        // process; `signal` has no other precondition.
        unsafe {
            libc::signal(libc::SIGINT, handler);
            libc::signal(libc::SIGTERM, handler);
        }
        let _ = std::thread::Builder::new()
            .name("granava-interrupt".into())
            .spawn(watch);
    }
}

fn watch() {
    let mut seen = 0;
    loop {
        std::thread::sleep(std::time::Duration::from_millis(50));
        let n = SIGNALS.load(Ordering::SeqCst);
        if n == seen {
            continue;
        }
        seen = n;
        let (stopping, kept) = match PLAN.lock() {
            Ok(p) => match p.as_ref() {
                Some(p) => (p.stopping.clone(), (p.kept)()),
                None => (None, NOTHING_KEPT.to_string()),
            },
            Err(_) => (None, NOTHING_KEPT.to_string()),
        };
        use std::io::Write as _;
        let mut se = std::io::stderr().lock();
        match stopping {
            Some(s) if n == 1 => {
                let _ = writeln!(
                    se,
                    "\ninterrupted: {s} (interrupt again to stop at once: {kept})"
                );
            }
            _ => {
                let _ = writeln!(se, "\ninterrupted: {kept}");
                drop(se);
                super::outdir::release_held_locks();
                std::process::exit(EXIT_STATUS as i32);
            }
        }
    }
}

/// What an interrupted command without a plan keeps.
const NOTHING_KEPT: &str = "nothing was kept: the output folder holds no complete result (its completeness marker, summary.json or manifest.json, is written last). Run the command again";
