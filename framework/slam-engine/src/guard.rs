//! Stage calls made safe: an error or a panic in a plugin becomes an [`EngineError`] naming
//! the plugin (and the scan), and the time a call takes is added to its stage's account.

use std::fmt;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::{Duration, Instant};

use slam_core::SlamError;

/// An error of a run: which plugin failed on which scan, or what was wrong with the input.
#[derive(Clone, Debug, PartialEq)]
pub struct EngineError {
    pub message: String,
    /// Whether a plugin failed: a stage call returned an error, panicked, or returned what
    /// its contract rules out (the message names the plugin). Callers report it apart from
    /// bad input (`slam` exits with its own code).
    pub plugin_failed: bool,
}

impl EngineError {
    pub fn new(message: impl Into<String>) -> Self {
        EngineError {
            message: message.into(),
            plugin_failed: false,
        }
    }

    pub fn of_plugin(message: impl Into<String>) -> Self {
        EngineError {
            message: message.into(),
            plugin_failed: true,
        }
    }
}

impl fmt::Display for EngineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for EngineError {}

/// Runs one stage call, turning an error or a panic into an error that names the plugin.
pub fn guarded<T>(label: &str, f: impl FnOnce() -> Result<T, SlamError>) -> Result<T, EngineError> {
    let _in = crate::crash::InPlugin::enter(label);
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(EngineError::of_plugin(format!("{label}: {e}"))),
        Err(p) => Err(EngineError::of_plugin(format!(
            "{label} panicked: {}",
            slam_core::error::panic_message(&*p)
        ))),
    }
}

/// Which scan a stage call is on, for its error; formatted only when there is one.
#[derive(Clone, Copy, Debug)]
pub struct ScanAt {
    pub index: usize,
    pub stamp: f64,
}

impl fmt::Display for ScanAt {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "scan {}, stamp {:.6}", self.index, self.stamp)
    }
}

/// [`guarded`] for a call on one scan: the error also says which (`at`).
pub fn guarded_on<T>(
    at: &ScanAt,
    label: &str,
    f: impl FnOnce() -> Result<T, SlamError>,
) -> Result<T, EngineError> {
    guarded(label, f).map_err(|mut e| {
        e.message = format!("{} ({at})", e.message);
        e
    })
}

pub(crate) fn timed<T>(acc: &mut Duration, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let v = f();
    *acc += t.elapsed();
    v
}
