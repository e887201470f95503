use std::fmt;
use std::panic::{AssertUnwindSafe, catch_unwind};

use serde::Serialize;
use slam_core::StageKind;

/// How a check ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    Passed,
    Failed,
    /// The check does not apply (e.g. no built-in cell model provides the layers a matcher
    /// reads); the detail says why.
    Skipped,
}

/// One check: what was tested, how it ended, and the measurement behind it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Check {
    pub name: &'static str,
    pub outcome: Outcome,
    pub detail: String,
}

impl Check {
    pub fn pass(name: &'static str, detail: impl Into<String>) -> Check {
        Check {
            name,
            outcome: Outcome::Passed,
            detail: detail.into(),
        }
    }

    pub fn fail(name: &'static str, detail: impl Into<String>) -> Check {
        Check {
            name,
            outcome: Outcome::Failed,
            detail: detail.into(),
        }
    }

    pub fn skip(name: &'static str, detail: impl Into<String>) -> Check {
        Check {
            name,
            outcome: Outcome::Skipped,
            detail: detail.into(),
        }
    }

    /// Passes when `ok`, with the same detail either way.
    pub fn expect(name: &'static str, ok: bool, detail: impl Into<String>) -> Check {
        if ok {
            Check::pass(name, detail)
        } else {
            Check::fail(name, detail)
        }
    }
}

/// The checks of one plugin.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConformanceReport {
    pub kind: String,
    pub plugin: String,
    /// Where the plugin came from (built in, or the library's path).
    pub origin: String,
    pub checks: Vec<Check>,
}

impl ConformanceReport {
    pub fn new(kind: StageKind, name: &str, origin: impl Into<String>) -> Self {
        ConformanceReport {
            kind: kind.to_string(),
            plugin: name.to_owned(),
            origin: origin.into(),
            checks: Vec::new(),
        }
    }

    /// No check failed.
    pub fn passed(&self) -> bool {
        self.checks.iter().all(|c| c.outcome != Outcome::Failed)
    }

    pub fn failed_checks(&self) -> impl Iterator<Item = &Check> {
        self.checks.iter().filter(|c| c.outcome == Outcome::Failed)
    }

    /// The outcome of the check called `name`, if it ran.
    pub fn outcome(&self, name: &str) -> Option<Outcome> {
        self.checks
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.outcome)
    }
}

impl fmt::Display for ConformanceReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} plugin `{}` ({}): {}",
            self.kind,
            self.plugin,
            self.origin,
            if self.passed() { "conforms" } else { "FAILS" }
        )?;
        for c in &self.checks {
            let mark = match c.outcome {
                Outcome::Passed => "ok  ",
                Outcome::Failed => "FAIL",
                Outcome::Skipped => "skip",
            };
            writeln!(f, "  {mark} {:<32} {}", c.name, c.detail)?;
        }
        Ok(())
    }
}

/// Runs `f`, turning a panic into an error message (the plugin's own boundary should already
/// have turned it into an error; a panic reaching here is itself a finding).
pub fn no_panic<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    catch_unwind(AssertUnwindSafe(f))
        .map_err(|p| format!("panicked: {}", slam_core::error::panic_message(&*p)))
}

/// Bits of a pose, for bit-for-bit comparisons.
pub(crate) fn pose_bits(p: &slam_core::Pose2) -> [u64; 3] {
    [p.x, p.y, p.theta].map(f64::to_bits)
}
