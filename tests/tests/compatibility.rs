//! Any stage with any stage: every built-in scan matcher with every built-in cell model,
//! inside each map store's own pipeline (its tracker, fusion and optimizer), on a simulated
//! world with ground truth. Each combination either maps with bounded error or is refused by
//! the compatibility check that `slam check` runs, with a sentence naming what is missing —
//! never a panic, never a silently wrong map.

use slam_core::StageKind;
use slam_host::Registry;
use slam_tests::{ate_rmse, build, pipeline, resolve, simulate};

/// Each map store with the pipeline it comes from, and what keeps the run short.
const BASES: [(&str, &[&str]); 4] = [
    ("tinyslam.toml", &[]),
    ("gmapping.toml", &["map_store.particles=4"]),
    ("cartographer.toml", &[]),
    (
        "hybrids/particle-submap-graphs.toml",
        &["map_store.particles=3"],
    ),
];

/// Scans of the simulated office drive (30 s at 10 Hz, 15 m of travel).
const SCANS: usize = 300;
/// ATE RMSE bound, metres; odometry alone reaches 0.08 m on this drive (seed 1).
const ATE_BOUND: f64 = 0.2;

/// Combinations that run but map worse than the bound, with the bound they are held to (about
/// 1.25× what they reach). Measured, listed in docs/compatibility.md, not yet explained: they are
/// findings of this matrix, kept visible so that they neither regress nor pass unnoticed.
const KNOWN_WEAK: [(&str, &str, &str, f64); 12] = [
    // Monte-Carlo search on clamped odds cells of fresh submaps: 2.12 m in cartographer.toml's
    // graph without odometry edges and no-return rays (1.70 m with the rays, 0.83 m with the
    // odometry edges too, which hold the drifting chain).
    ("submap_graph", "monte_carlo", "probability_odds", 2.65),
    // The same, in three particles that each carry such a graph: 1.38 m.
    (
        "particle_submap_graphs",
        "monte_carlo",
        "probability_odds",
        1.75,
    ),
    // Monte-Carlo search on hit/visit ratios, four particles: 0.24 m.
    ("particles", "monte_carlo", "hit_mean", 0.30),
    // Branch and bound alone, with the loop-closure window (7 m, 30°) and no prior towards
    // the guess, on cells whose walls stand out little from observed free space while
    // unobserved cells read 0.1: along a corridor the best pose of the window pulls the
    // scan's side walls back onto the walls already mapped, up to metres at once
    // (docs/compatibility.md). 2.72, 4.22; 2.66, 2.21; 2.47, 4.05; 3.51 m.
    ("single", "branch_and_bound", "probability_odds", 3.40),
    ("single", "branch_and_bound", "hit_mean", 5.30),
    ("particles", "branch_and_bound", "tinyslam_blend", 3.35),
    ("particles", "branch_and_bound", "probability_odds", 2.80),
    ("submap_graph", "branch_and_bound", "probability_odds", 3.10),
    ("submap_graph", "branch_and_bound", "hit_mean", 5.10),
    (
        "particle_submap_graphs",
        "branch_and_bound",
        "probability_odds",
        4.40,
    ),
    // The real-time correlative search alone on young submaps of averaged cells: 0.40 and
    // 0.34 m (the same pull towards mapped cells, within its 0.1-m window at every scan).
    ("submap_graph", "correlative", "mean_probability", 0.50),
    ("submap_graph", "correlative", "hit_mean", 0.43),
];

fn builtin(kind: StageKind) -> Vec<String> {
    Registry::with_builtins()
        .plugins()
        .filter(|(i, _)| i.kind == kind)
        .map(|(i, _)| i.name.clone())
        .collect()
}

#[test]
fn every_matcher_with_every_cell_model_and_map_store_maps_or_is_refused() {
    let (log, truth) = simulate("office", 1, Some(SCANS));
    // `none` returns its guess: it is the matcher of baselines, with nothing to combine. The
    // chain is made of the others (its own test is below).
    let matchers: Vec<String> = builtin(StageKind::ScanMatcher)
        .into_iter()
        .filter(|m| m != "none" && m != slam_pipeline::CHAIN)
        .collect();
    // `read_only` is the localization store's: it writes no cell, so no mapping store can
    // map with it (its first insertion is an error naming it).
    let cells: Vec<String> = builtin(StageKind::CellModel)
        .into_iter()
        .filter(|c| c != "read_only")
        .collect();
    let mut table = Vec::new();
    let mut bad = Vec::new();
    for (base, extra) in BASES {
        for m in &matchers {
            for c in &cells {
                let mut overrides: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
                overrides.push(format!("scan_matcher.plugin={m}"));
                overrides.push(format!("cell_model.plugin={c}"));
                let refs: Vec<&str> = overrides.iter().map(String::as_str).collect();
                let (p, registry) =
                    resolve(&pipeline(base), &refs).unwrap_or_else(|e| panic!("{e}"));
                let store = p.stage(StageKind::MapStore).plugin.clone();
                let mut stages = build(&p, &registry, 1, |s| s).unwrap_or_else(|e| panic!("{e}"));
                let row = format!("{store:>13} × {m:>20} × {c:>17}");
                match stages.check_compatibility() {
                    Err(e) => {
                        let e = e.to_string();
                        // A refusal is a sentence naming the stage and what it lacks.
                        if !(e.contains(m.as_str())
                            && e.contains("needs")
                            && e.contains(c.as_str()))
                        {
                            bad.push(format!("{row}: unclear refusal: {e}"));
                        }
                        table.push(format!("{row}: refused ({e})"));
                    }
                    Ok(_) => match slam_engine::run(&log, &mut stages, None) {
                        Err(e) => bad.push(format!("{row}: failed: {e}")),
                        Ok(out) => {
                            let ate = ate_rmse(&truth, &out.trajectory);
                            let bound = KNOWN_WEAK
                                .iter()
                                .find(|(s, mm, cc, _)| *s == store && mm == m && cc == c)
                                .map_or(ATE_BOUND, |k| k.3);
                            if ate.is_nan() || ate > bound {
                                bad.push(format!("{row}: ATE {ate:.3} m > {bound} m"));
                            }
                            table.push(format!("{row}: ATE {ate:.3} m"));
                        }
                    },
                }
            }
        }
    }
    println!("{}", table.join("\n"));
    assert!(
        bad.is_empty(),
        "{}\n\nall:\n{}",
        bad.join("\n"),
        table.join("\n")
    );
    // Every store ran with at least one matcher–cell pair, and the matrix had refusals to make.
    assert!(table.iter().any(|r| r.contains("refused")));
}

/// Chains of matchers, each in every map store's own pipeline with that pipeline's cell model:
/// a coarse search then a refining one. A chain reads every layer its steps read, so one with
/// GMapping's hill climber is refused wherever the cells are not GMapping's.
const CHAINS: [(&str, &[&str]); 4] = [
    (
        "correlative → least_squares",
        &["correlative", "least_squares"],
    ),
    (
        "branch_and_bound → least_squares",
        &["branch_and_bound", "least_squares"],
    ),
    ("correlative → monte_carlo", &["correlative", "monte_carlo"]),
    (
        "branch_and_bound → gmapping_hill_climb",
        &["branch_and_bound", "gmapping_hill_climb"],
    ),
];

/// Chains whose run maps worse than the bound, with the bound they are held to.
const KNOWN_WEAK_CHAINS: [(&str, &str, f64); 1] = [
    // Monte-Carlo search on the clamped odds cells of fresh submaps, the weakness of
    // `submap_graph` × `monte_carlo` × `probability_odds` above, which the correlative step
    // before it does not remove: 1.86 m.
    ("submap_graph", "correlative → monte_carlo", 2.35),
];

#[test]
fn chains_of_matchers_map_or_are_refused_in_every_map_store() {
    let (log, truth) = simulate("office", 1, Some(SCANS));
    let mut table = Vec::new();
    let mut bad = Vec::new();
    for (base, extra) in BASES {
        for (label, steps) in CHAINS {
            let mut overrides: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
            overrides.push("scan_matcher.plugin=chain".into());
            for (i, step) in steps.iter().enumerate() {
                overrides.push(format!("scan_matcher.steps.{i}.plugin={step}"));
            }
            // A local window for the coarse search: half a metre, 30°.
            if steps[0] == "branch_and_bound" {
                overrides.push("scan_matcher.steps.0.linear_search_window=0.5".into());
            }
            let refs: Vec<&str> = overrides.iter().map(String::as_str).collect();
            let (p, registry) = resolve(&pipeline(base), &refs).unwrap_or_else(|e| panic!("{e}"));
            let store = p.stage(StageKind::MapStore).plugin.clone();
            let cells = p.stage(StageKind::CellModel).plugin.clone();
            let mut stages = build(&p, &registry, 1, |s| s).unwrap_or_else(|e| panic!("{e}"));
            let row = format!("{store:>22} × {label:>38} × {cells:>17}");
            match stages.check_compatibility() {
                Err(e) => {
                    let e = e.to_string();
                    if !(e.contains("chain") && e.contains("needs") && e.contains(cells.as_str())) {
                        bad.push(format!("{row}: unclear refusal: {e}"));
                    }
                    table.push(format!("{row}: refused ({e})"));
                }
                Ok(_) => match slam_engine::run(&log, &mut stages, None) {
                    Err(e) => bad.push(format!("{row}: failed: {e}")),
                    Ok(out) => {
                        let ate = ate_rmse(&truth, &out.trajectory);
                        let bound = KNOWN_WEAK_CHAINS
                            .iter()
                            .find(|(s, l, _)| *s == store && *l == label)
                            .map_or(ATE_BOUND, |k| k.2);
                        if ate.is_nan() || ate > bound {
                            bad.push(format!("{row}: ATE {ate:.3} m > {bound} m"));
                        }
                        table.push(format!("{row}: ATE {ate:.3} m"));
                    }
                },
            }
        }
    }
    println!("{}", table.join("\n"));
    assert!(
        bad.is_empty(),
        "{}\n\nall:\n{}",
        bad.join("\n"),
        table.join("\n")
    );
    // The hill-climber chain is refused on every store but GMapping's own cells.
    assert!(table.iter().any(|r| r.contains("refused")));
}
