//! The scan matchers any pipeline can use as its local matcher (`branch_and_bound`,
//! `correlative`) and chains of matchers (`[scan_matcher] plugin = "chain"`), on the
//! simulated office: what each recovers, that a chain is the composition it claims to be (bit
//! for bit where it must be), and that it is deterministic and refuses bad input.

use slam_core::grid::TiledGrid;
use slam_core::stages::{CellModel, MatchContext, MatchResult, ScanMatcher};
use slam_core::{Pose2, Scan, Stage, StageKind, StampedPose, normalize_angle};
use slam_host::Registry;
use slam_pipeline::{PipelineDoc, ResolvedStage, resolve};
use slam_tests::{in_pool, pipeline, same_run, simulate};

/// Noise-free office scans and a map of the first 60 at their true poses in clamped-odds cells.
fn office_map() -> (Vec<Scan>, Vec<StampedPose>, TiledGrid) {
    let cfg = slam_sim::SimConfig {
        world: "office".into(),
        seed: 3,
        ..Default::default()
    }
    .without_noise();
    let out = slam_sim::simulate(&cfg).unwrap();
    let scans: Vec<Scan> = (0..out.log.scans.len())
        .map(|k| out.log.scan(k).0)
        .collect();
    let cells = cells_odds::ProbabilityOdds::new(cells_odds::OddsParams::default()).unwrap();
    let mut g = TiledGrid::new(0.05, cells.layout().defaults.clone());
    for (scan, truth) in scans.iter().zip(&out.ground_truth).take(60) {
        let fp = cells.footprint(&scan.view(), &truth.pose, 0.05);
        cells
            .integrate(&mut g.view_mut(&fp), &scan.view(), &truth.pose, 1.0)
            .unwrap();
    }
    (scans, out.ground_truth, g)
}

/// The scan matcher of `cartographer.toml` with `overrides`, built by the registry as a run
/// builds it.
fn matcher(overrides: &[&str]) -> Box<dyn ScanMatcher> {
    let registry = Registry::with_builtins();
    let mut doc = PipelineDoc::load(&pipeline("cartographer.toml")).unwrap();
    for o in overrides {
        doc.apply_override(o).unwrap();
    }
    let p = resolve(&doc, &registry).unwrap_or_else(|e| panic!("{e}"));
    let stage: &ResolvedStage = p.stage(StageKind::ScanMatcher);
    match registry.create(stage, 1).unwrap_or_else(|e| panic!("{e}")) {
        Stage::ScanMatcher(m) => m,
        _ => unreachable!(),
    }
}

fn err(a: &Pose2, b: &Pose2) -> (f64, f64) {
    (
        (a.x - b.x).hypot(a.y - b.y),
        normalize_angle(a.theta - b.theta).abs(),
    )
}

fn bits(r: &MatchResult) -> ([u64; 5], u32) {
    (
        [r.pose.x, r.pose.y, r.pose.theta, r.score, r.initial_score].map(f64::to_bits),
        r.evaluations,
    )
}

const CTX: MatchContext = MatchContext {
    step: 0,
    hypothesis: 0,
};

/// The chain of the real-time correlative search and least squares, as `cartographer.toml`'s
/// least squares has them (its online search switched off in the chain).
const CORRELATIVE_THEN_LEAST_SQUARES: [&str; 6] = [
    "scan_matcher.plugin=chain",
    "scan_matcher.steps.0.plugin=correlative",
    // Cartographer's search as it is: no preference for the guess among near ties.
    "scan_matcher.steps.0.score_tolerance=0",
    "scan_matcher.steps.1.plugin=least_squares",
    "scan_matcher.steps.1.occupied_space_weight=1.0",
    "scan_matcher.steps.1.rotation_weight=40.0",
];

#[test]
fn correlative_then_least_squares_is_least_squares_with_its_online_search_bit_for_bit() {
    let (scans, gt, grid) = office_map();
    let online = matcher(&[]); // cartographer.toml: use_online_correlative_scan_matching = true
    let chain = matcher(&CORRELATIVE_THEN_LEAST_SQUARES);
    let mut moved = 0;
    for k in [10usize, 25, 40, 55] {
        let t = gt[k].pose;
        for (dx, dy, dt) in [(0.06, -0.04, 0.2), (-0.08, 0.05, -0.3), (0.0, 0.0, 0.0)] {
            let guess = Pose2::new(t.x + dx, t.y + dy, t.theta + dt);
            let a = online
                .match_scan(&scans[k].view(), &grid.view(), &guess, &CTX)
                .unwrap();
            let b = chain
                .match_scan(&scans[k].view(), &grid.view(), &guess, &CTX)
                .unwrap();
            assert_eq!(
                bits(&a),
                bits(&b),
                "scan {k} from {guess:?}: {a:?} vs {b:?}"
            );
            moved += usize::from(a.pose != guess);
        }
    }
    assert!(moved >= 8, "the matches moved the guess ({moved})");
    // Whole runs too: Cartographer with the chain is Cartographer.
    let (log, _) = simulate("office", 1, Some(250));
    let a = slam_tests::run(&pipeline("cartographer.toml"), &[], &log, 1).unwrap();
    let b = slam_tests::run(
        &pipeline("cartographer.toml"),
        &CORRELATIVE_THEN_LEAST_SQUARES,
        &log,
        1,
    )
    .unwrap();
    assert!(same_run(&a, &b), "the chain changed Cartographer's run");
}

/// A chain of one step is that plugin, draw for draw: step 0 gets the chain's seed.
#[test]
fn a_chain_of_one_random_step_is_that_plugin() {
    let (log, _) = simulate("office", 2, Some(200));
    let tiny = pipeline("tinyslam.toml");
    let a = slam_tests::run(&tiny, &[], &log, 7).unwrap();
    let one = [
        "scan_matcher.plugin=chain",
        "scan_matcher.steps.0.plugin=monte_carlo",
        "scan_matcher.steps.0.sigma_xy=0.05",
        "scan_matcher.steps.0.sigma_theta=0.2",
    ];
    let b = slam_tests::run(&tiny, &one, &log, 7).unwrap();
    assert!(same_run(&a, &b));
    let c = slam_tests::run(&tiny, &one, &log, 8).unwrap();
    assert!(!same_run(&a, &c), "the seed reaches the step");
}

#[test]
fn branch_and_bound_reaches_what_least_squares_cannot_and_least_squares_refines_it() {
    let (scans, gt, grid) = office_map();
    let bnb = matcher(&["scan_matcher.plugin=branch_and_bound"]);
    let lsq = matcher(&[]);
    let chain = matcher(&[
        "scan_matcher.plugin=chain",
        "scan_matcher.steps.0.plugin=branch_and_bound",
        "scan_matcher.steps.1.plugin=least_squares",
        // The prior holds a pose towards the prediction: off, the occupied space decides.
        "scan_matcher.steps.1.translation_weight=0",
        "scan_matcher.steps.1.rotation_weight=0",
    ]);
    let (mut worst_bnb, mut worst_chain, mut lsq_failed, mut n) = (0.0f64, 0.0f64, 0, 0);
    for k in [20usize, 35, 50] {
        let t = gt[k].pose;
        for i in 0..6 {
            let a = i as f64 * std::f64::consts::PI / 3.0;
            let turn = if i % 2 == 0 { 0.35 } else { -0.35 };
            let guess = Pose2::new(t.x + 0.5 * a.cos(), t.y + 0.5 * a.sin(), t.theta + turn);
            let s = scans[k].view();
            let b = bnb.match_scan(&s, &grid.view(), &guess, &CTX).unwrap();
            let c = chain.match_scan(&s, &grid.view(), &guess, &CTX).unwrap();
            let l = lsq.match_scan(&s, &grid.view(), &guess, &CTX).unwrap();
            let (eb, ec, el) = (err(&b.pose, &t), err(&c.pose, &t), err(&l.pose, &t));
            eprintln!("scan {k} guess {i}: b&b {eb:?}, chain {ec:?}, least squares {el:?}");
            worst_bnb = worst_bnb.max(eb.0 + 0.5 * eb.1);
            worst_chain = worst_chain.max(ec.0 + 0.5 * ec.1);
            lsq_failed += usize::from(el.0 > 0.1 || el.1 > 0.05);
            n += 1;
            // The chain's evaluations are both steps', its initial score the first step's.
            assert_eq!(c.initial_score, b.initial_score);
            assert!(c.evaluations > b.evaluations);
        }
    }
    assert!(
        lsq_failed == n,
        "least squares recovered {} of {n}",
        n - lsq_failed
    );
    assert!(worst_bnb < 0.05, "branch and bound: worst {worst_bnb}");
    // Off the search's lattice: least squares takes out the rest.
    assert!(
        worst_chain < 0.02 && worst_chain < worst_bnb,
        "chain: worst {worst_chain} (b&b {worst_bnb})"
    );
}

#[test]
fn chained_runs_are_deterministic_whatever_the_thread_count() {
    let (log, _) = simulate("office", 4, Some(150));
    let chain = [
        "scan_matcher.plugin=chain",
        "scan_matcher.steps.0.plugin=correlative",
        "scan_matcher.steps.1.plugin=monte_carlo",
        "scan_matcher.steps.1.sigma_xy=0.02",
    ];
    let tiny = pipeline("tinyslam.toml");
    let a = in_pool(1, || slam_tests::run(&tiny, &chain, &log, 3).unwrap());
    let b = in_pool(2, || slam_tests::run(&tiny, &chain, &log, 3).unwrap());
    let c = slam_tests::run(&tiny, &chain, &log, 3).unwrap();
    assert!(same_run(&a, &b) && same_run(&a, &c));
}

#[test]
fn a_non_finite_guess_is_an_error_naming_the_step() {
    let (scans, _, grid) = office_map();
    for m in [
        matcher(&["scan_matcher.plugin=branch_and_bound"]),
        matcher(&["scan_matcher.plugin=correlative"]),
    ] {
        let e = m
            .match_scan(
                &scans[5].view(),
                &grid.view(),
                &Pose2::new(0.0, f64::NAN, 0.0),
                &CTX,
            )
            .unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
    }
    let chain = matcher(&CORRELATIVE_THEN_LEAST_SQUARES);
    let e = chain
        .match_scan(
            &scans[5].view(),
            &grid.view(),
            &Pose2::new(f64::INFINITY, 0.0, 0.0),
            &CTX,
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("steps.0 (`correlative`): guess is not finite"),
        "{e}"
    );
}

#[test]
fn a_chain_reads_every_layer_its_steps_read_and_is_refused_without_them() {
    // GMapping's hill climber reads hit/visit layers; Cartographer's odds cells have none.
    let overrides = [
        "scan_matcher.plugin=chain",
        "scan_matcher.steps.0.plugin=correlative",
        "scan_matcher.steps.1.plugin=gmapping_hill_climb",
    ];
    let (p, registry) = slam_tests::resolve(&pipeline("cartographer.toml"), &overrides).unwrap();
    let stages = slam_tests::build(&p, &registry, 1, |s| s).unwrap();
    let layers = stages.scan_matcher.required_layers();
    assert!(layers.contains(&"hits".to_owned()), "{layers:?}");
    let e = stages.check_compatibility().unwrap_err().to_string();
    assert!(
        e.contains("scan matcher plugin `chain` needs cell layer(s) hits")
            && e.contains("probability_odds"),
        "{e}"
    );
}

#[test]
fn both_new_matchers_conform() {
    let registry = Registry::with_builtins();
    for name in ["branch_and_bound", "correlative"] {
        let r = slam_conformance::check_plugin(&registry, StageKind::ScanMatcher, name);
        println!("{r}");
        assert!(r.passed(), "{r}");
    }
}
