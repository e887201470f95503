//! The plugin author's path of `docs/writing-a-plugin.md`, for real: the example plugins of
//! every stage kind (scan matcher, optimizer, and the cell model, map store, tracker and fusion
//! of `stages-example`) are built as cdylibs, loaded at run time (by path, and from a pipeline
//! file), and pass the conformance checks exactly as their statically linked twins do; plugins
//! that break a contract fail them.

use slam_conformance::{Outcome, PipelineOutcome, check_plugin, run_substituted};
use slam_core::StageKind;
use slam_host::{PluginOrigin, Registry};
use slam_tests::build_cdylib;

fn with_library(package: &str, lib: &str) -> Registry {
    let mut r = Registry::with_builtins();
    r.load_library(&build_cdylib(package, lib), false)
        .unwrap_or_else(|e| panic!("{e}"));
    r
}

fn outcome(r: &slam_conformance::ConformanceReport, check: &str) -> Outcome {
    r.checks
        .iter()
        .find(|c| c.name == check)
        .unwrap_or_else(|| panic!("no check `{check}` in\n{r}"))
        .outcome
}

#[test]
fn the_example_optimizer_conforms_from_its_library_as_linked_statically() {
    let dynamic = with_library("optimizer-example-dylib", "slam_optimizer_example");
    assert!(matches!(
        dynamic.origin(StageKind::Optimizer, "example_dense_lm"),
        Some(PluginOrigin::Library(_))
    ));
    let mut fixed = Registry::with_builtins();
    for f in optimizer_example::plugins() {
        fixed.add(f, PluginOrigin::Builtin).unwrap();
    }
    let a = check_plugin(&dynamic, StageKind::Optimizer, "example_dense_lm");
    let b = check_plugin(&fixed, StageKind::Optimizer, "example_dense_lm");
    assert!(a.passed(), "{a}");
    // The same measurements, to the last digit printed, through the ABI or not.
    let details = |r: &slam_conformance::ConformanceReport| {
        r.checks
            .iter()
            .map(|c| c.detail.clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(details(&a), details(&b));
    assert_eq!(outcome(&a, "recovers a simulated loop"), Outcome::Passed);
}

#[test]
fn the_example_matcher_conforms_and_a_faulty_one_does_not() {
    let r = with_library("matcher-example-dylib", "slam_matcher_example");
    let good = check_plugin(&r, StageKind::ScanMatcher, "example_window_search");
    assert!(good.passed(), "{good}");
    assert_eq!(
        outcome(&good, "corrects perturbed guesses"),
        Outcome::Passed
    );
    assert_eq!(
        outcome(&good, "maps in the reference pipeline"),
        Outcome::Passed
    );

    // Panics on its third call: the checks that reach it fail, naming the panic.
    let bad = check_plugin(&r, StageKind::ScanMatcher, "example_faulty");
    assert!(!bad.passed(), "{bad}");
    let failed: Vec<&str> = bad.failed_checks().map(|c| c.name).collect();
    assert!(failed.contains(&"corrects perturbed guesses"), "{bad}");
    assert!(
        bad.failed_checks()
            .all(|c| c.detail.contains("deliberate fault")),
        "{bad}"
    );
}

#[test]
fn checks_fail_plugins_that_do_not_do_their_job() {
    // The no-op optimizer leaves a drifted loop as it is.
    let r = Registry::with_builtins();
    let none = check_plugin(&r, StageKind::Optimizer, "none");
    assert_eq!(
        outcome(&none, "recovers a simulated loop"),
        Outcome::Failed,
        "{none}"
    );
    assert_eq!(
        outcome(&none, "refuses bad graphs"),
        Outcome::Passed,
        "{none}"
    );
    assert_eq!(
        outcome(&none, "keeps fixed nodes fixed"),
        Outcome::Passed,
        "{none}"
    );
    // The built-in front end conforms.
    let mc = check_plugin(&r, StageKind::ScanMatcher, "monte_carlo");
    assert!(mc.passed(), "{mc}");
}

#[test]
fn a_pipeline_loads_the_example_optimizer_by_path() {
    let lib = build_cdylib("optimizer-example-dylib", "slam_optimizer_example");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("with-example-optimizer.toml");
    std::fs::write(
        &file,
        format!(
            "extends = \"{}\"\n[optimizer]\nplugin = \"example_dense_lm\"\nlibrary = \"{}\"\nmax_iterations = 20\n",
            slam_tests::pipeline("tinyslam.toml").display(),
            lib.display()
        ),
    )
    .unwrap();
    let (p, registry) = slam_tests::resolve(&file, &[]).unwrap();
    let stage = p.stage(StageKind::Optimizer);
    assert_eq!(stage.plugin, "example_dense_lm");
    assert!(p.to_toml_string().contains("max_iterations = 20"));
    assert!(matches!(
        registry.origin(StageKind::Optimizer, "example_dense_lm"),
        Some(PluginOrigin::Library(_))
    ));
    // An out-of-range value is refused with the file and line.
    std::fs::write(
        &file,
        std::fs::read_to_string(&file)
            .unwrap()
            .replace("= 20", "= 0"),
    )
    .unwrap();
    let e = slam_tests::resolve(&file, &[]).unwrap_err();
    assert!(e.contains("with-example-optimizer.toml:5"), "{e}");
    assert!(e.contains("max_iterations"), "{e}");
}

/// The conformance bound of the reference pipeline (docs/writing-a-plugin.md).
const ATE_BOUND: f64 = 0.15;

#[test]
fn the_example_cell_model_map_store_tracker_and_fusion_work_loaded_as_linked() {
    let loaded = with_library("stages-example-dylib", "slam_stages_example");
    let mut linked = Registry::with_builtins();
    for f in stages_example::plugins() {
        linked.add(f, PluginOrigin::Builtin).unwrap();
    }
    for (kind, name) in [
        (StageKind::CellModel, "example_beta_cells"),
        (StageKind::MapStore, "example_keyframes"),
        (StageKind::Tracker, "example_blended_odometry"),
        (StageKind::Fusion, "example_gated_fusion"),
    ] {
        assert!(
            matches!(loaded.origin(kind, name), Some(PluginOrigin::Library(_))),
            "{kind} {name}"
        );
        // In the reference pipeline on 300 noisy simulated office scans, from the library and
        // linked in: within the bound, and the same trajectory to the bit.
        let from_library = run_substituted(&loaded, &[(kind, name)], 1, 1);
        let from_code = run_substituted(&linked, &[(kind, name)], 1, 1);
        let (
            PipelineOutcome::Ran {
                ate_rmse,
                trajectory: a,
            },
            PipelineOutcome::Ran { trajectory: b, .. },
        ) = (&from_library, &from_code)
        else {
            panic!("{kind} {name}: {from_library:?} / {from_code:?}");
        };
        println!("{kind} {name}: ATE RMSE {ate_rmse:.3} m");
        assert!(
            *ate_rmse <= ATE_BOUND,
            "{kind} {name}: ATE RMSE {ate_rmse:.3} m"
        );
        assert!(
            a.len() == 300 && slam_tests::same_bits(a, b),
            "{kind} {name}"
        );

        // The conformance checks of its kind pass on the library, with the measurements of
        // the linked code.
        let report = check_plugin(&loaded, kind, name);
        assert!(report.passed(), "{report}");
        assert!(report.checks.len() >= 6, "{report}");
        let twin = check_plugin(&linked, kind, name);
        let details = |r: &slam_conformance::ConformanceReport| {
            r.checks
                .iter()
                .map(|c| c.detail.replace(&r.origin, ""))
                .collect::<Vec<_>>()
        };
        assert_eq!(details(&report), details(&twin), "{kind} {name}");
    }
}

#[test]
fn the_example_matcher_and_optimizer_give_the_linked_codes_trajectory_when_loaded() {
    // The matcher in the reference pipeline, from its library and linked in.
    let loaded = with_library("matcher-example-dylib", "slam_matcher_example");
    let mut linked = Registry::with_builtins();
    for f in matcher_example::plugins() {
        linked.add(f, PluginOrigin::Builtin).unwrap();
    }
    let sub = [(StageKind::ScanMatcher, "example_window_search")];
    match (
        run_substituted(&loaded, &sub, 1, 2),
        run_substituted(&linked, &sub, 1, 2),
    ) {
        (
            PipelineOutcome::Ran {
                ate_rmse,
                trajectory: a,
            },
            PipelineOutcome::Ran { trajectory: b, .. },
        ) => {
            assert!(ate_rmse <= ATE_BOUND, "ATE RMSE {ate_rmse:.3} m");
            assert!(slam_tests::same_bits(&a, &b));
        }
        other => panic!("{other:?}"),
    }

    // The optimizer in Cartographer's pipeline, whose submap store submits pose graphs.
    let lib = build_cdylib("optimizer-example-dylib", "slam_optimizer_example");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("cartographer-with-example-optimizer.toml");
    std::fs::write(
        &file,
        format!(
            "extends = \"{}\"\n[optimizer]\nplugin = \"example_dense_lm\"\nlibrary = \"{}\"\n",
            slam_tests::pipeline("cartographer.toml").display(),
            lib.display()
        ),
    )
    .unwrap();
    let (log, truth) = slam_tests::simulate("office", 1, Some(300));
    let (p, from_library) = slam_tests::resolve(&file, &[]).unwrap();
    let mut with_code = Registry::with_builtins();
    for f in optimizer_example::plugins() {
        with_code.add(f, PluginOrigin::Builtin).unwrap();
    }
    let mut runs = Vec::new();
    for registry in [&from_library, &with_code] {
        let mut stages = slam_tests::build(&p, registry, 1, |s| s).unwrap();
        runs.push(slam_engine::run(&log, &mut stages, None).unwrap());
    }
    assert!(!runs[0].optimizations.is_empty());
    let ate = slam_tests::ate_rmse(&truth, &runs[0].trajectory);
    assert!(ate <= 0.2, "ATE RMSE {ate:.3} m");
    assert!(slam_tests::same_run(&runs[0], &runs[1]));
}
