//! What a plugin declares about itself that decides which other stages it makes sense with,
//! and the rules that check a pipeline's six plugins against each other before a run.
//!
//! Some combinations run without an error and still degenerate: a particle store behind a
//! tracker that predicts the same motion for every particle keeps copies of one hypothesis,
//! an optimizer behind a store that submits no pose graph never runs. The layouts and
//! parameters of such a pipeline are fine; only what the plugins *do* tells it apart. So a
//! plugin declares that in its [`PluginInfo`](crate::PluginInfo) (carried across the ABI by
//! name), and [`check`] applies the rules of docs/compatibility.md to a pipeline's plugins.
//!
//! A capability is declared true, declared false, or not declared: rules fire only on what
//! both sides declared, so a plugin that declares nothing is never refused or warned about.

use std::fmt;

use crate::plugin::{PluginInfo, StageKind};

/// A property of a plugin that a compatibility rule reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Capability {
    /// Map store: keeps more than one hypothesis (particles).
    KeepsHypotheses,
    /// Map store: its hypotheses are told apart by the tracker's per-hypothesis draws; with
    /// a tracker that predicts the same motion for each they stay copies of one another.
    NeedsStochasticTracker,
    /// Map store: weighs its hypotheses by the scan matcher's log-likelihood alone; with a
    /// matcher that reports none, the weights stay equal and it never resamples.
    NeedsLikelihood,
    /// Map store: hands pose graphs to the optimizer.
    SubmitsPoseGraphs,
    /// Map store: searches loop-closure constraints through the host's `[loop_closure]` role
    /// ([`crate::loop_closure`]); only such a store takes that table.
    ClosesLoops,
    /// Scan matcher: reports a log-likelihood of the scan at its pose
    /// ([`MatchResult::log_likelihood`](crate::stages::MatchResult)).
    ReportsLikelihood,
    /// Tracker: draws a different motion for each hypothesis.
    Stochastic,
    /// Optimizer: moves the poses of the graphs it is given (a no-op optimizer does not).
    Optimizes,
}

impl Capability {
    pub const ALL: [Capability; 8] = [
        Capability::KeepsHypotheses,
        Capability::NeedsStochasticTracker,
        Capability::NeedsLikelihood,
        Capability::SubmitsPoseGraphs,
        Capability::ClosesLoops,
        Capability::ReportsLikelihood,
        Capability::Stochastic,
        Capability::Optimizes,
    ];

    /// The name it is declared and carried by.
    pub fn name(self) -> &'static str {
        match self {
            Capability::KeepsHypotheses => "keeps_hypotheses",
            Capability::NeedsStochasticTracker => "needs_stochastic_tracker",
            Capability::NeedsLikelihood => "needs_likelihood",
            Capability::SubmitsPoseGraphs => "submits_pose_graphs",
            Capability::ClosesLoops => "closes_loops",
            Capability::ReportsLikelihood => "reports_likelihood",
            Capability::Stochastic => "stochastic",
            Capability::Optimizes => "optimizes",
        }
    }

    pub fn from_name(name: &str) -> Option<Capability> {
        Capability::ALL.into_iter().find(|c| c.name() == name)
    }

    /// The stage kind whose plugins declare it.
    pub fn kind(self) -> StageKind {
        match self {
            Capability::KeepsHypotheses
            | Capability::NeedsStochasticTracker
            | Capability::NeedsLikelihood
            | Capability::SubmitsPoseGraphs
            | Capability::ClosesLoops => StageKind::MapStore,
            Capability::ReportsLikelihood => StageKind::ScanMatcher,
            Capability::Stochastic => StageKind::Tracker,
            Capability::Optimizes => StageKind::Optimizer,
        }
    }
}

impl fmt::Display for Capability {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The capabilities a plugin declared, each true or false; the others are not declared.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Capabilities(Vec<(Capability, bool)>);

impl Capabilities {
    /// Declares `values` (a later value for the same capability wins).
    pub fn new(values: &[(Capability, bool)]) -> Capabilities {
        let mut c = Capabilities::default();
        for &(k, v) in values {
            c.set(k, v);
        }
        c
    }

    pub fn set(&mut self, capability: Capability, value: bool) {
        match self.0.iter_mut().find(|(k, _)| *k == capability) {
            Some(e) => e.1 = value,
            None => {
                self.0.push((capability, value));
                self.0.sort();
            }
        }
    }

    /// The declared value, None when the plugin did not declare it.
    pub fn get(&self, capability: Capability) -> Option<bool> {
        self.0
            .iter()
            .find(|(k, _)| *k == capability)
            .map(|(_, v)| *v)
    }

    /// Every declared capability with its value, in [`Capability`] order.
    pub fn declared(&self) -> &[(Capability, bool)] {
        &self.0
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// What a rule does with a pipeline it matches: refuse it when its result would be wrong,
/// warn when the result is right but the combination wastes or misleads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Severity {
    Refuse,
    Warn,
}

/// One rule that a pipeline's plugins matched.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Finding {
    pub severity: Severity,
    /// The rule's name (docs/compatibility.md).
    pub rule: &'static str,
    /// One line naming the stages and their plugins.
    pub message: String,
}

/// A rule: its name, severity, the two capabilities it reads (stage and declared value
/// that make it fire) and the sentence it says.
struct Rule {
    name: &'static str,
    severity: Severity,
    when: [(Capability, bool); 2],
    says: fn(&str, &str) -> String,
}

/// The rules, as docs/compatibility.md lists them. Each reads one capability of two stages
/// and fires when both are declared with the values given.
const RULES: [Rule; 4] = [
    Rule {
        name: "identical-hypotheses",
        severity: Severity::Warn,
        when: [
            (Capability::NeedsStochasticTracker, true),
            (Capability::Stochastic, false),
        ],
        says: |store, tracker| {
            format!(
                "{store} keeps hypotheses that only the tracker's draws tell apart, but {tracker} predicts the same motion for every one: they stay copies of one another, the cost of all of them for the result of one; use a stochastic tracker (one that samples motion per hypothesis) or a single-hypothesis store"
            )
        },
    },
    Rule {
        name: "unweighted-hypotheses",
        severity: Severity::Warn,
        when: [
            (Capability::NeedsLikelihood, true),
            (Capability::ReportsLikelihood, false),
        ],
        says: |store, matcher| {
            format!(
                "{store} weighs its hypotheses by the scan matcher's log-likelihood, but {matcher} reports none: every weight stays equal and the hypotheses are never resampled (the result is one of independently sampled trajectories, not the one the scans support best)"
            )
        },
    },
    Rule {
        name: "optimizer-without-graphs",
        severity: Severity::Warn,
        when: [
            (Capability::SubmitsPoseGraphs, false),
            (Capability::Optimizes, true),
        ],
        says: |store, optimizer| {
            format!(
                "{optimizer} never runs: {store} submits no pose graph, so the run makes 0 optimisations; use a store that submits pose graphs (a submap graph) or the no-op optimizer `none`"
            )
        },
    },
    Rule {
        name: "sampled-single-hypothesis",
        severity: Severity::Warn,
        when: [
            (Capability::KeepsHypotheses, false),
            (Capability::Stochastic, true),
        ],
        says: |store, tracker| {
            format!(
                "{tracker} draws a random motion for each hypothesis, but {store} keeps only one: its prediction is the odometry with noise added and nothing to choose among; use a deterministic tracker or a store that keeps hypotheses"
            )
        },
    },
];

/// The names of the rules, for documentation and tests.
pub fn rule_names() -> Vec<&'static str> {
    RULES.iter().map(|r| r.name).collect()
}

/// Applies the rules to a pipeline's plugins (one [`PluginInfo`] per stage kind; kinds that
/// are missing match no rule). Each finding names both stages and their plugins.
pub fn check(plugins: &[PluginInfo]) -> Vec<Finding> {
    let of = |kind: StageKind| plugins.iter().find(|p| p.kind == kind);
    let label = |p: &PluginInfo| format!("{} plugin `{}`", p.kind, p.name);
    let mut out = Vec::new();
    for r in &RULES {
        let [(a, va), (b, vb)] = r.when;
        let (Some(pa), Some(pb)) = (of(a.kind()), of(b.kind())) else {
            continue;
        };
        if pa.capabilities.get(a) == Some(va) && pb.capabilities.get(b) == Some(vb) {
            out.push(Finding {
                severity: r.severity,
                rule: r.name,
                message: format!("{} ({})", (r.says)(&label(pa), &label(pb)), r.name),
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use Capability::*;

    fn info(kind: StageKind, name: &str, caps: &[(Capability, bool)]) -> PluginInfo {
        PluginInfo {
            kind,
            name: name.into(),
            version: "1".into(),
            summary: String::new(),
            params: Vec::new(),
            capabilities: Capabilities::new(caps),
        }
    }

    fn rules_fired(plugins: &[PluginInfo]) -> Vec<&'static str> {
        check(plugins).into_iter().map(|f| f.rule).collect()
    }

    #[test]
    fn each_rule_fires_on_what_both_stages_declared_and_only_then() {
        let particles = info(
            StageKind::MapStore,
            "particles",
            &[
                (KeepsHypotheses, true),
                (NeedsStochasticTracker, true),
                (NeedsLikelihood, true),
                (SubmitsPoseGraphs, false),
            ],
        );
        let single = info(
            StageKind::MapStore,
            "single",
            &[
                (KeepsHypotheses, false),
                (NeedsStochasticTracker, false),
                (NeedsLikelihood, false),
                (SubmitsPoseGraphs, false),
            ],
        );
        let odometry = info(StageKind::Tracker, "odometry", &[(Stochastic, false)]);
        let sampled = info(StageKind::Tracker, "sampled", &[(Stochastic, true)]);
        let hill = info(StageKind::ScanMatcher, "hill", &[(ReportsLikelihood, true)]);
        let lsq = info(StageKind::ScanMatcher, "lsq", &[(ReportsLikelihood, false)]);
        let spa = info(StageKind::Optimizer, "spa", &[(Optimizes, true)]);
        let none = info(StageKind::Optimizer, "none", &[(Optimizes, false)]);

        let run =
            |p: &[&PluginInfo]| rules_fired(&p.iter().map(|p| (*p).clone()).collect::<Vec<_>>());
        assert!(
            run(&[&particles, &sampled, &hill, &none]).is_empty(),
            "GMapping"
        );
        assert!(run(&[&single, &odometry, &lsq, &none]).is_empty());
        assert_eq!(
            run(&[&particles, &odometry, &hill, &none]),
            ["identical-hypotheses"]
        );
        assert_eq!(
            run(&[&particles, &sampled, &lsq, &none]),
            ["unweighted-hypotheses"]
        );
        assert_eq!(
            run(&[&single, &odometry, &hill, &spa]),
            ["optimizer-without-graphs"]
        );
        assert_eq!(
            run(&[&single, &sampled, &hill, &none]),
            ["sampled-single-hypothesis"]
        );
        // Nothing declared, nothing said: a plugin of another author is never judged on
        // what it did not claim.
        let mute = |p: &PluginInfo| info(p.kind, &p.name, &[]);
        assert!(run(&[&mute(&particles), &odometry, &lsq, &spa]).is_empty());
        assert!(run(&[&particles, &mute(&odometry), &mute(&lsq), &mute(&spa)]).is_empty());

        let f = check(&[particles.clone(), odometry.clone()]);
        assert_eq!(f[0].severity, Severity::Warn);
        assert!(
            f[0].message
                .starts_with("map store plugin `particles` keeps hypotheses")
                && f[0]
                    .message
                    .contains("tracker plugin `odometry` predicts the same motion"),
            "{}",
            f[0].message
        );
    }

    #[test]
    fn capabilities_keep_one_value_each_and_round_trip_by_name() {
        let c = Capabilities::new(&[(Stochastic, true), (Optimizes, false), (Stochastic, false)]);
        assert_eq!(c.declared(), [(Stochastic, false), (Optimizes, false)]);
        assert_eq!(c.get(Stochastic), Some(false));
        assert_eq!(c.get(KeepsHypotheses), None);
        for k in Capability::ALL {
            assert_eq!(Capability::from_name(k.name()), Some(k));
        }
        assert_eq!(Capability::from_name("flies"), None);
    }
}
