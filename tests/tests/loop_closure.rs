//! The loop closure is built from the stages its pipeline names (`[loop_closure]`): the
//! configured matchers are the ones called, each finished submap is prepared once, and the
//! table is refused where nothing would run it.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use matcher_branch_and_bound::{BranchAndBoundMatcher, BranchAndBoundParams};
use slam_core::grid::GridView;
use slam_core::stages::{CloudPoint, MatchContext, MatchResult, PreparedMap, ScanMatcher};
use slam_core::{Pose2, Result, ScanView, Stage, StageKind, factory};
use slam_host::{PluginOrigin, Registry};
use slam_tests::{pipeline, resolve, same_run, simulate, store_stat as stat};

static PREPARES: AtomicUsize = AtomicUsize::new(0);
static MATCHES: AtomicUsize = AtomicUsize::new(0);

/// `branch_and_bound`, counting what the loop closure asks of it.
struct Counting(BranchAndBoundMatcher);

impl ScanMatcher for Counting {
    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> Result<MatchResult> {
        self.0.match_scan(scan, map, guess, ctx)
    }

    fn prepare(&self, map: &GridView<'_>) -> Result<Option<PreparedMap>> {
        PREPARES.fetch_add(1, Ordering::Relaxed);
        self.0.prepare(map)
    }

    fn match_cloud(
        &self,
        cloud: &[CloudPoint],
        map: &GridView<'_>,
        prepared: Option<&PreparedMap>,
        guess: &Pose2,
        ctx: &MatchContext,
    ) -> Result<MatchResult> {
        MATCHES.fetch_add(1, Ordering::Relaxed);
        self.0.match_cloud(cloud, map, prepared, guess, ctx)
    }
}

fn registry_with_counting() -> Registry {
    let mut r = Registry::with_builtins();
    r.add(
        factory::<BranchAndBoundParams>(
            StageKind::ScanMatcher,
            "counting_branch_and_bound",
            "1",
            "branch_and_bound, counting its preparations and cloud matches",
            |p, _| {
                Ok(Stage::ScanMatcher(Box::new(Counting(
                    BranchAndBoundMatcher::new(p)?,
                ))))
            },
        ),
        PluginOrigin::Builtin,
    )
    .unwrap();
    r
}

/// Runs `file` (text of a pipeline beside `pipelines/`) with `overrides` on `log` through
/// `registry`.
fn run_text(
    registry: &Registry,
    text: &str,
    overrides: &[&str],
    log: &slam_io::Log,
) -> slam_engine::RunOutput {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("lc.toml");
    let text = text.replace("PIPELINES", &pipeline("").display().to_string());
    std::fs::write(&file, text).unwrap();
    let mut doc = slam_pipeline::PipelineDoc::load(&file).unwrap();
    for o in overrides {
        doc.apply_override(o).unwrap();
    }
    let p = slam_pipeline::resolve(&doc, registry).unwrap();
    let mut stages = slam_host::build_stages(&p, registry, 3).unwrap();
    slam_engine::run(log, &mut stages, None).unwrap()
}

/// Small submaps and no online correlative search, so that submaps finish and the loop
/// closure runs within a short log.
const FAST: [&str; 2] = [
    "scan_matcher.use_online_correlative_scan_matching=false",
    "map_store.num_range_data=20",
];

#[test]
fn the_loop_closure_runs_the_matchers_its_pipeline_names_and_prepares_each_submap_once() {
    let (log, _) = simulate("loop", 6, Some(600));
    let registry = registry_with_counting();
    let shipped = run_text(
        &registry,
        "extends = \"PIPELINES/cartographer.toml\"\n",
        &FAST,
        &log,
    );
    assert_eq!(PREPARES.load(Ordering::Relaxed), 0);
    let counted = run_text(
        &registry,
        "extends = \"PIPELINES/cartographer.toml\"\n",
        &[
            FAST[0],
            FAST[1],
            "loop_closure.steps.0.plugin=counting_branch_and_bound",
            "loop_closure.steps.0.score_tolerance=0",
        ],
        &log,
    );
    let (prepares, matches) = (
        PREPARES.load(Ordering::Relaxed),
        MATCHES.load(Ordering::Relaxed),
    );
    let pairs = stat(&counted, "candidate_pairs_matched");
    eprintln!("{prepares} preparations, {matches} cloud matches, {pairs} pairs");
    assert!(pairs > 10.0, "the loop closure ran: {pairs} pairs");
    assert_eq!(
        matches as f64, pairs,
        "every pair goes through the named search"
    );
    assert!(
        prepares >= 1 && (prepares as f64) <= stat(&counted, "submaps"),
        "once per finished submap matched against, not per pair: {prepares}"
    );
    // The same search under another name: the same run, bit for bit.
    assert!(same_run(&shipped, &counted));
}

#[test]
fn another_search_gives_other_constraints() {
    let (log, _) = simulate("loop", 6, Some(600));
    let registry = Registry::with_builtins();
    let shipped = run_text(
        &registry,
        "extends = \"PIPELINES/cartographer.toml\"\n",
        &FAST,
        &log,
    );
    // The real-time correlative search in a 0.3 m / 20° window instead of branch and bound.
    let correlative = run_text(
        &registry,
        "extends = \"PIPELINES/cartographer.toml\"\n",
        &[
            FAST[0],
            FAST[1],
            "loop_closure.steps.0.plugin=correlative",
            "loop_closure.steps.0.linear_search_window=0.3",
            "loop_closure.min_score=0.3",
        ],
        &log,
    );
    // Other constraints move the graph, and with it which pairs lie within reach.
    assert!(stat(&correlative, "candidate_pairs_matched") > 10.0);
    let evaluations = |o| stat(o, "loop_closure_search_evaluations");
    assert_ne!(evaluations(&shipped), evaluations(&correlative));
    assert!(!same_run(&shipped, &correlative));
}

#[test]
fn a_loop_closure_where_nothing_runs_it_and_unknown_keys_are_refused_with_their_place() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let f = dir.path().join(name);
        std::fs::write(
            &f,
            text.replace("PIPELINES", &pipeline("").display().to_string()),
        )
        .unwrap();
        f
    };
    let err = |f: &Path| resolve(f, &[]).map(|_| ()).unwrap_err();
    let tiny = write(
        "tiny.toml",
        "extends = \"PIPELINES/tinyslam.toml\"\n\n[loop_closure]\nsampling_ratio = 0.3\n",
    );
    let e = err(&tiny);
    assert!(
        e.contains("tiny.toml:3:2: [loop_closure]: map store `single` searches no loop closures"),
        "{e}"
    );
    let typo = write(
        "typo.toml",
        "extends = \"PIPELINES/cartographer.toml\"\n[loop_closure]\nsampling_rate = 0.3\n",
    );
    let e = err(&typo);
    assert!(
        e.contains("typo.toml:3:1: unknown key `sampling_rate` for [loop_closure]; valid keys: sampling_ratio"),
        "{e}"
    );
    let step = write(
        "step.toml",
        "extends = \"PIPELINES/cartographer.toml\"\n[[loop_closure.steps]]\nplugin = \"branch_and_bound\"\nwindow = 3\n",
    );
    let e = err(&step);
    assert!(
        e.contains("step.toml:4:1: unknown key `steps.0.window` for scan matcher plugin `branch_and_bound` (step 0 of the loop closure)"),
        "{e}"
    );
    let plugin = write(
        "plugin.toml",
        "extends = \"PIPELINES/cartographer.toml\"\n[loop_closure]\nplugin = \"branch_and_bound\"\n",
    );
    let e = err(&plugin);
    assert!(
        e.contains("plugin.toml:3:10: [loop_closure] has no plugin of its own"),
        "{e}"
    );
    // A store that closes loops and is given no table gets Cartographer's.
    let (p, _) = resolve(&pipeline("hybrids/tinyslam-loops.toml"), &[]).unwrap();
    let lc = p.loop_closure.expect("the default loop closure");
    assert!(!lc.written);
    let names: Vec<String> = lc
        .step_stages(&Registry::with_builtins())
        .unwrap()
        .into_iter()
        .map(|s| s.plugin)
        .collect();
    assert_eq!(names, ["branch_and_bound", "least_squares"]);
}

#[test]
fn a_precomputation_budget_frees_stacks_out_of_reach_and_changes_nothing_else() {
    let (log, _) = simulate("loop", 6, Some(900));
    let registry = Registry::with_builtins();
    let text = "extends = \"PIPELINES/cartographer.toml\"\n";
    // A reach shorter than the loop, so that submaps fall out of it.
    let reach = "loop_closure.max_constraint_distance=4";
    let unbounded = run_text(
        &registry,
        text,
        &[
            FAST[0],
            FAST[1],
            reach,
            "map_store.precomputation_budget_mib=0",
        ],
        &log,
    );
    // A budget below one stack: every stack out of reach is freed.
    let tight = run_text(
        &registry,
        text,
        &[
            FAST[0],
            FAST[1],
            reach,
            "map_store.precomputation_budget_mib=0.01",
        ],
        &log,
    );
    let (built, freed) = (
        stat(&tight, "precomputations_built"),
        stat(&tight, "precomputations_freed"),
    );
    eprintln!(
        "unbounded: {} built, peak {} B; budget: {built} built, {freed} freed, peak {} B",
        stat(&unbounded, "precomputations_built"),
        stat(&unbounded, "precomputation_bytes_peak"),
        stat(&tight, "precomputation_bytes_peak")
    );
    assert_eq!(stat(&unbounded, "precomputations_freed"), 0.0);
    // Every submap's stack is built once either way on this drive (none is paired again once
    // it is out of reach); the real logs rebuild some (docs/cartographer.md, "Memory").
    assert!(freed > 0.0 && built >= stat(&unbounded, "precomputations_built"));
    assert!(stat(&tight, "precomputation_bytes") < stat(&unbounded, "precomputation_bytes"));
    // Matches do not depend on whether their map was prepared: the same run, bit for bit.
    assert!(slam_tests::same_bits(
        &unbounded.trajectory,
        &tight.trajectory
    ));
    assert!(slam_tests::same_bits(
        &unbounded.trajectory_online,
        &tight.trajectory_online
    ));
    assert!(slam_tests::same_map(&unbounded.map, &tight.map));
    assert_eq!(
        stat(&unbounded, "loop_closure_constraints"),
        stat(&tight, "loop_closure_constraints")
    );
}
