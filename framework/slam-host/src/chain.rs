//! The chained scan matcher (`[scan_matcher] plugin = "chain"`): scan matchers run one after
//! the other, each starting from the pose the step before returned.
//!
//! The chain is composed by the host, not a plugin: a plugin cannot build other plugins. Its
//! steps are ordinary scan matcher stages built by the [`Registry`](crate::Registry) from the
//! pipeline's `[[scan_matcher.steps]]` tables (slam-pipeline's `chain_steps`), built in or from
//! plugin libraries alike. A step gets its seed from the chain's: step 0 the chain's own (so a
//! chain of one step is that plugin, draw for draw), step N > 0 the seed derived from it and
//! `steps.N`.
//!
//! What a chain's match is made of:
//!
//! * **pose**: the last step's. Step 0 matches from the tracker's guess (`match_scan`); every
//!   later step from the pose the step before returned, with the guess as the prediction its
//!   prior may refer to ([`ScanMatcher::match_scan_from`]: `least_squares` keeps its
//!   translation residual towards the prediction, as it does after its own correlative
//!   search).
//! * **initial_score**: the first step's, the score of the guess itself.
//! * **score**: the last step's that scored a pose (`evaluations > 0`; a `none` step or a step
//!   that had no points scores nothing), else the last step's. Steps score on their own
//!   scales, so the chain's score is on that step's scale.
//! * **log_likelihood**: the last step's that reports one (non-zero; 0 means "none", as the
//!   contract has it), evaluated at that step's pose, which later steps may have refined; 0
//!   if no step reports one.
//! * **evaluations**: the sum over the steps (saturating).
//! * **required_layers**: every layer any step reads, in step order, once.
//!
//! A step's error or panic is the chain's error, naming the step (`steps.N`) and its plugin; a
//! step that returns a non-finite pose is an error too, before the next step starts from it.

use std::panic::{AssertUnwindSafe, catch_unwind};

use slam_core::grid::GridView;
use slam_core::params::ParamValues;
use slam_core::stages::{MatchContext, MatchResult, ScanMatcher};
use slam_core::{
    PluginFactory, PluginInfo, Pose2, Result, ScanView, SlamError, Stage, StageKind, factory,
};

/// The name of the chained scan matcher in pipeline files.
pub use slam_pipeline::CHAIN;

/// Scan matchers run in order; see the module documentation for what their match is made of.
pub struct ChainMatcher {
    steps: Vec<(String, Box<dyn ScanMatcher>)>,
}

impl ChainMatcher {
    /// A chain of the given steps (the plugin name of each, for errors), in order.
    pub fn new(steps: Vec<(String, Box<dyn ScanMatcher>)>) -> Result<Self> {
        if steps.is_empty() {
            return Err(SlamError::new("a chain needs at least one step"));
        }
        Ok(ChainMatcher { steps })
    }

    /// The plugin name of each step, in order.
    pub fn step_names(&self) -> Vec<&str> {
        self.steps.iter().map(|(n, _)| n.as_str()).collect()
    }

    fn step<T>(&self, i: usize, f: impl FnOnce(&dyn ScanMatcher) -> Result<T>) -> Result<T> {
        let (name, m) = &self.steps[i];
        match catch_unwind(AssertUnwindSafe(|| f(&**m))) {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(e)) => Err(SlamError::new(format!("steps.{i} (`{name}`): {e}"))),
            Err(p) => Err(SlamError::new(format!(
                "steps.{i} (`{name}`) panicked: {}",
                slam_core::error::panic_message(&*p)
            ))),
        }
    }
}

impl ScanMatcher for ChainMatcher {
    fn required_layers(&self) -> Vec<String> {
        let mut layers: Vec<String> = Vec::new();
        for i in 0..self.steps.len() {
            // A step that panics here panics the chain's call, with the step named: the caller
            // (the engine's compatibility check) reports it as the chain's panic.
            let step = match self.step(i, |m| Ok(m.required_layers())) {
                Ok(layers) => layers,
                Err(e) => panic!("{e}"),
            };
            for l in step {
                if !layers.contains(&l) {
                    layers.push(l);
                }
            }
        }
        layers
    }

    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> Result<MatchResult> {
        let mut first: Option<MatchResult> = None;
        let mut scored: Option<f64> = None;
        let mut log_likelihood = 0.0;
        let mut evaluations = 0u32;
        let mut pose = *guess;
        let mut last_score = 0.0;
        for i in 0..self.steps.len() {
            let r = if i == 0 {
                self.step(i, |m| m.match_scan(scan, map, guess, ctx))?
            } else {
                self.step(i, |m| m.match_scan_from(scan, map, guess, &pose, ctx))?
            };
            if !r.pose.is_finite() {
                return Err(SlamError::new(format!(
                    "steps.{i} (`{}`) returned a non-finite pose {:?}",
                    self.steps[i].0, r.pose
                )));
            }
            first.get_or_insert(r);
            if r.evaluations > 0 {
                scored = Some(r.score);
            }
            if r.log_likelihood != 0.0 {
                log_likelihood = r.log_likelihood;
            }
            evaluations = evaluations.saturating_add(r.evaluations);
            last_score = r.score;
            pose = r.pose;
        }
        let first = first.expect("a chain has at least one step");
        Ok(MatchResult {
            pose,
            score: scored.unwrap_or(last_score),
            initial_score: first.initial_score,
            log_likelihood,
            evaluations,
        })
    }
}

slam_core::params! {
    /// The chain's own keys: none; its steps' keys are `steps.N.KEY` (slam-pipeline's chain).
    struct ChainParams {}
}

/// What `slam plugins` lists for the chain: its steps' keys, `N` standing for the step's
/// index.
fn info() -> PluginInfo {
    let mut info = factory::<ChainParams>(
        StageKind::ScanMatcher,
        CHAIN,
        env!("CARGO_PKG_VERSION"),
        "Scan matchers run in order, each from the pose the step before returned (e.g. branch_and_bound, then least_squares): one [[scan_matcher.steps]] table per step; pose from the last step, initial_score from the first, score from the last that scored a pose, log_likelihood from the last that reports one (docs/architecture.md)",
        |_: ChainParams, _| Err(SlamError::new("unreachable")),
    )
    .info();
    info.params = vec![
        slam_core::params::ParamSpec::new(
            "steps.N.plugin",
            String::new(),
            "The scan matcher of step N (N = 0, 1, …: the [[scan_matcher.steps]] tables in file order); required. Any scan matcher but the chain",
        ),
        slam_core::params::ParamSpec::new(
            "steps.N.library",
            String::new(),
            "The plugin library of step N's plugin when it is not built in (as a stage's `library`, relative to the file)",
        ),
        slam_core::params::ParamSpec::new(
            "steps.N.KEY",
            String::new(),
            "Every parameter of step N's plugin, as `slam plugins` lists it for that plugin, validated against its specs; --set and sweeps address it as scan_matcher.steps.N.KEY",
        ),
    ];
    info
}

/// The chain's registry entry. It only describes the chain: the registry builds chains
/// itself (`Registry::create`), from the steps of a resolved pipeline.
struct ChainFactory;

impl PluginFactory for ChainFactory {
    fn info(&self) -> PluginInfo {
        info()
    }

    fn create(&self, _params: &ParamValues, _seed: u64) -> Result<Stage> {
        Err(SlamError::new(format!(
            "`{CHAIN}` is built by the host from the steps of a pipeline's [[scan_matcher.steps]] tables"
        )))
    }
}

/// The chain, for the host to register with the built-in plugins.
pub fn plugins() -> Vec<Box<dyn PluginFactory>> {
    vec![Box::new(ChainFactory)]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A matcher that moves the guess by a fixed offset and reports what it was given.
    struct Shift {
        by: Pose2,
        score: f64,
        evaluations: u32,
        log_likelihood: f64,
        layers: Vec<String>,
    }

    impl ScanMatcher for Shift {
        fn required_layers(&self) -> Vec<String> {
            self.layers.clone()
        }

        fn match_scan(
            &self,
            _scan: &ScanView<'_>,
            _map: &GridView<'_>,
            guess: &Pose2,
            _ctx: &MatchContext,
        ) -> Result<MatchResult> {
            if !guess.is_finite() {
                return Err(SlamError::new("guess is not finite"));
            }
            Ok(MatchResult {
                pose: guess.compose(&self.by),
                score: self.score,
                initial_score: self.score - 0.5,
                log_likelihood: self.log_likelihood,
                evaluations: self.evaluations,
            })
        }
    }

    fn shift(dx: f64, score: f64, evaluations: u32, ll: f64, layers: &[&str]) -> Box<Shift> {
        Box::new(Shift {
            by: Pose2::new(dx, 0.0, 0.0),
            score,
            evaluations,
            log_likelihood: ll,
            layers: layers.iter().map(|s| s.to_string()).collect(),
        })
    }

    const CTX: MatchContext = MatchContext {
        step: 0,
        hypothesis: 0,
    };

    #[test]
    fn a_chain_composes_its_steps_results_as_documented() {
        let grid = slam_core::grid::TiledGrid::new(0.05, vec![0.5]);
        let scan = slam_core::Scan::default();
        let chain = ChainMatcher::new(vec![
            ("a".into(), shift(1.0, 0.9, 10, -3.0, &["hits"])),
            ("b".into(), shift(0.5, 0.7, 5, 0.0, &["visits", "hits"])),
            ("none".into(), shift(0.25, 0.0, 0, 0.0, &[])),
        ])
        .unwrap();
        let r = chain
            .match_scan(&scan.view(), &grid.view(), &Pose2::new(1.0, 2.0, 0.0), &CTX)
            .unwrap();
        // Each step starts where the one before ended.
        assert_eq!(r.pose, Pose2::new(2.75, 2.0, 0.0));
        assert_eq!(r.initial_score, 0.4, "the first step's");
        assert_eq!(r.score, 0.7, "the last step that scored a pose");
        assert_eq!(r.log_likelihood, -3.0, "the last step that reports one");
        assert_eq!(r.evaluations, 15);
        assert_eq!(chain.required_layers(), vec!["hits", "visits"]);
    }

    #[test]
    fn errors_and_panics_name_the_step() {
        struct Panics;
        impl ScanMatcher for Panics {
            fn match_scan(
                &self,
                _: &ScanView<'_>,
                _: &GridView<'_>,
                _: &Pose2,
                _: &MatchContext,
            ) -> Result<MatchResult> {
                panic!("boom")
            }
        }
        let grid = slam_core::grid::TiledGrid::new(0.05, vec![0.5]);
        let scan = slam_core::Scan::default();
        let chain = ChainMatcher::new(vec![
            ("a".into(), shift(1.0, 0.9, 10, 0.0, &[])),
            ("p".into(), Box::new(Panics)),
        ])
        .unwrap();
        let e = chain
            .match_scan(&scan.view(), &grid.view(), &Pose2::IDENTITY, &CTX)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "steps.1 (`p`) panicked: boom");
        let nan = Pose2::new(f64::NAN, 0.0, 0.0);
        let e = chain
            .match_scan(&scan.view(), &grid.view(), &nan, &CTX)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "steps.0 (`a`): guess is not finite");
        let to_nan = ChainMatcher::new(vec![
            ("a".into(), shift(f64::INFINITY, 0.9, 1, 0.0, &[])),
            ("b".into(), shift(1.0, 0.9, 1, 0.0, &[])),
        ])
        .unwrap();
        let e = to_nan
            .match_scan(&scan.view(), &grid.view(), &Pose2::IDENTITY, &CTX)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("steps.0 (`a`) returned a non-finite pose"),
            "{e}"
        );
        assert!(ChainMatcher::new(Vec::new()).is_err());
    }
}
