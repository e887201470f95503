//! The plugin author's path of `docs/writing-a-plugin.md`, for real: the example scan matcher
//! and optimizer are built as cdylibs, loaded at run time (by path, and from a pipeline file),
//! and pass the conformance checks exactly as their statically linked twins do; plugins that
//! break a contract fail them.

use slam_conformance::{Outcome, check_plugin};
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
