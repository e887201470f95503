/*!
Scan matcher plugin `"none"`: no search, the guess is returned as the match.

It is the matcher of baselines whose fusion ignores matches (`pipelines/odometry.toml`): a
pipeline with it declares that it has no matching to tune, so a sweep's scan-matcher parameters
do not apply to it (docs/sweeps.md), and no time is spent scoring scans. Its score is 0 for
every scan: there is nothing it measured.
*/

use slam_core::capabilities::Capability;
use slam_core::grid::GridView;
use slam_core::stages::{MatchContext, MatchResult, ScanMatcher};
use slam_core::{Pose2, Result, ScanView, Stage, StageKind, factory};

slam_core::params! {
    /// The `none` matcher has no parameters.
    pub struct NoneParams {}
}

/// The `none` scan matcher.
pub struct NoMatching;

impl ScanMatcher for NoMatching {
    fn match_scan(
        &self,
        _scan: &ScanView<'_>,
        _map: &GridView<'_>,
        guess: &Pose2,
        _ctx: &MatchContext,
    ) -> Result<MatchResult> {
        Ok(MatchResult {
            pose: *guess,
            score: 0.0,
            initial_score: 0.0,
            log_likelihood: 0.0,
            evaluations: 0,
        })
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![
        factory::<NoneParams>(
            StageKind::ScanMatcher,
            "none",
            env!("CARGO_PKG_VERSION"),
            "No matching: returns the guess (for baselines whose fusion ignores matches)",
            |_, _seed| Ok(Stage::ScanMatcher(Box::new(NoMatching))),
        )
        .with_capabilities(&[(Capability::ReportsLikelihood, false)]),
    ]
}
