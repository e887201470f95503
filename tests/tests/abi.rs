//! The plugin boundary: the ABI adapters, loading a library built as a cdylib, refusing an
//! incompatible one, and reporting a panicking plugin as an error.

use slam_host::{PluginOrigin, Registry};
use slam_pipeline::{PipelineDoc, resolve};
use slam_tests::{
    build, build_against_core_variant, build_cdylib, build_fixture_cdylib, pipeline, repo_root,
    same_bits, simulate,
};

fn example_library() -> std::path::PathBuf {
    build_cdylib("matcher-example-dylib", "slam_matcher_example")
}

/// Resolves tinySLAM with overrides against a given registry.
fn tinyslam_with(registry: &Registry, overrides: &[String]) -> slam_pipeline::ResolvedPipeline {
    let mut doc = PipelineDoc::load(&pipeline("tinyslam.toml")).unwrap();
    for o in overrides {
        doc.apply_override(o).unwrap();
    }
    resolve(&doc, registry).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn builtins_through_the_abi_adapters_give_identical_results() {
    let (log, _) = simulate("office", 3, Some(250));
    let registry = Registry::with_builtins();
    let p = tinyslam_with(&registry, &[]);
    let mut native = build(&p, &registry, 11, |s| s).unwrap();
    let mut via_abi = build(&p, &registry, 11, slam_abi::import::round_trip).unwrap();
    let a = slam_engine::run(&log, &mut native, None).unwrap();
    let b = slam_engine::run(&log, &mut via_abi, None).unwrap();
    assert!(same_bits(&a.trajectory, &b.trajectory));
    assert!(slam_tests::same_map(&a.map, &b.map));
}

#[test]
fn a_plugin_loaded_from_its_cdylib_matches_the_same_code_linked_statically() {
    let lib = example_library();
    let (log, _) = simulate("office", 5, Some(120));
    let overrides = vec![
        "scan_matcher.plugin=example_window_search".to_owned(),
        "scan_matcher.window_xy=0.06".to_owned(),
        "scan_matcher.window_theta=0.03".to_owned(),
    ];

    let mut dynamic = Registry::with_builtins();
    let names = dynamic.load_library(&lib, false).unwrap();
    assert!(
        names.contains(&"example_window_search".to_owned()),
        "{names:?}"
    );
    assert!(matches!(
        dynamic.origin(slam_core::StageKind::ScanMatcher, "example_window_search"),
        Some(PluginOrigin::Library(_))
    ));

    let mut fixed = Registry::with_builtins();
    for f in matcher_example::plugins() {
        fixed.add(f, PluginOrigin::Builtin).unwrap();
    }

    let pd = tinyslam_with(&dynamic, &overrides);
    let ps = tinyslam_with(&fixed, &overrides);
    assert_eq!(
        pd.to_toml_string(),
        ps.to_toml_string(),
        "the library reports the same parameter specs"
    );
    let (dl, st) = (
        &pd.stage(slam_core::StageKind::ScanMatcher).info,
        &ps.stage(slam_core::StageKind::ScanMatcher).info,
    );
    assert_eq!(dl, st, "and the same description, capabilities included");
    assert_eq!(
        dl.capabilities
            .get(slam_core::capabilities::Capability::ReportsLikelihood),
        Some(false),
        "declared capabilities cross the boundary"
    );
    let a = slam_engine::run(&log, &mut build(&pd, &dynamic, 2, |s| s).unwrap(), None).unwrap();
    let b = slam_engine::run(&log, &mut build(&ps, &fixed, 2, |s| s).unwrap(), None).unwrap();
    assert!(
        same_bits(&a.trajectory, &b.trajectory),
        "dlopen'ed and static plugin disagree"
    );
}

#[test]
fn a_pipeline_names_a_library_by_path() {
    let lib = example_library();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("external.toml");
    std::fs::write(
        &file,
        format!(
            "extends = \"{}\"\n[scan_matcher]\nplugin = \"example_window_search\"\nlibrary = \"{}\"\n",
            pipeline("tinyslam.toml").display(),
            lib.display()
        ),
    )
    .unwrap();
    let (p, registry) = slam_tests::resolve(&file, &[]).unwrap();
    assert_eq!(
        p.stage(slam_core::StageKind::ScanMatcher).plugin,
        "example_window_search"
    );
    let (log, _) = simulate("office", 1, Some(30));
    slam_engine::run(&log, &mut build(&p, &registry, 0, |s| s).unwrap(), None).unwrap();
}

fn faulty_run(registry: &Registry, mode: &str) -> String {
    let (log, _) = simulate("office", 1, Some(40));
    let p = tinyslam_with(
        registry,
        &[
            "scan_matcher.plugin=example_faulty".to_owned(),
            "scan_matcher.on_call=3".to_owned(),
            format!("scan_matcher.mode={mode}"),
        ],
    );
    let mut stages = build(&p, registry, 0, |s| s).unwrap();
    slam_engine::run(&log, &mut stages, None)
        .expect_err("the faulty plugin fails the run")
        .to_string()
}

#[test]
fn a_panic_inside_a_library_plugin_is_an_error_naming_the_plugin() {
    let mut registry = Registry::with_builtins();
    registry.load_library(&example_library(), false).unwrap();
    let e = faulty_run(&registry, "panic");
    assert!(
        e.contains("scan matcher plugin `example_faulty`")
            && e.contains("deliberate fault on call 3"),
        "{e}"
    );
    let e = faulty_run(&registry, "error");
    assert!(
        e.contains("scan matcher plugin `example_faulty`: deliberate error on call 3"),
        "{e}"
    );
    // The process is still alive and the library still usable.
    let e = faulty_run(&registry, "panic");
    assert!(e.contains("panicked"), "{e}");
}

#[test]
fn a_panic_inside_a_builtin_plugin_is_an_error_naming_the_plugin() {
    let mut registry = Registry::with_builtins();
    for f in matcher_example::plugins() {
        registry.add(f, PluginOrigin::Builtin).unwrap();
    }
    let e = faulty_run(&registry, "panic");
    assert!(
        e.contains("scan matcher plugin `example_faulty` panicked: deliberate fault on call 3"),
        "{e}"
    );
}

#[test]
fn a_library_built_against_another_abi_is_refused_in_one_line() {
    let target = repo_root().join("target").join("fixtures");
    let lib = build_fixture_cdylib(
        &repo_root().join("tests/fixtures/abi-mismatch"),
        "abi_mismatch_plugin",
        &target,
    );
    let mut registry = Registry::with_builtins();
    let e = registry
        .load_library(&lib, false)
        .expect_err("incompatible library refused")
        .to_string();
    assert!(!e.contains('\n'), "one line: {e}");
    assert!(
        e.contains(&lib.display().to_string()),
        "names the file: {e}"
    );
    assert!(
        e.contains("incompatible") || e.contains("rebuild"),
        "says why: {e}"
    );
    assert!(
        e.contains(
            "`SlamPluginLib`: another field: this host has `contract`, the library `plugins`"
        ),
        "names the type and field without --verbose: {e}"
    );
    let verbose = registry
        .load_library(&lib, true)
        .expect_err("still refused")
        .to_string();
    assert!(
        verbose.lines().count() > 10,
        "--verbose shows the layout report"
    );
}

/// A library whose only difference is a semantic one: its slam-core has 16×16-cell tiles.
/// Every type has the host's layout, so abi_stable accepts it; without the contract
/// fingerprint it would load and read the wrong cell of every grid (simulator ATE 1.13 m
/// instead of 0.025 m).
#[test]
fn a_library_built_against_another_tile_size_is_refused_in_one_line() {
    let lib = build_against_core_variant("tile-shift-4", |path, text| {
        if path != "src/grid.rs" {
            return text;
        }
        let from = "pub const TILE_SHIFT: u32 = 5;";
        assert!(text.contains(from), "grid.rs no longer says `{from}`");
        text.replace(from, "pub const TILE_SHIFT: u32 = 4;")
    });
    let mut registry = Registry::with_builtins();
    let e = registry
        .load_library(&lib, false)
        .expect_err("a library with other tiles is refused")
        .to_string();
    assert!(!e.contains('\n'), "one line: {e}");
    assert!(
        e.contains(&lib.display().to_string()),
        "names the file: {e}"
    );
    assert!(
        e.contains(
            "built against slam-core with 16×16-cell tiles (TILE_SHIFT 4); this host uses 32×32-cell tiles (TILE_SHIFT 5)"
        ) && e.ends_with("rebuild the plugin against this slam-core"),
        "names the difference: {e}"
    );
    assert!(
        registry
            .plugins()
            .all(|(i, _)| i.name != "core_variant_probe"),
        "nothing of it is registered"
    );
}

/// A library built against slam-core 0.2.0: abi_stable refuses every slam-core type in it.
/// The line says so once and names a type, without `--verbose`.
#[test]
fn a_library_built_against_another_slam_core_version_is_refused_once_naming_a_type() {
    let lib = build_against_core_variant("version-0.2", |path, text| {
        if path != "Cargo.toml" {
            return text;
        }
        let from = "\nversion.workspace = true\n";
        assert!(
            text.contains(from),
            "slam-core's Cargo.toml no longer says `{from}`"
        );
        text.replace(from, "\nversion = \"0.2.0\"\n")
    });
    let mut registry = Registry::with_builtins();
    let e = registry
        .load_library(&lib, false)
        .expect_err("a library of another slam-core version is refused")
        .to_string();
    assert!(!e.contains('\n'), "one line: {e}");
    assert!(
        e.contains(&lib.display().to_string()),
        "names the file: {e}"
    );
    assert!(
        e.matches("package version").count() <= 1,
        "said once, not once per type: {e}"
    );
    assert!(
        e.contains("its slam-core is version 0.2.0, this host's is 0.1.0"),
        "names the package and both versions: {e}"
    );
    assert!(e.contains('`'), "names a type: {e}");
    assert!(e.len() < 600, "a line, not a report: {e}");
    let verbose = registry
        .load_library(&lib, true)
        .expect_err("still refused")
        .to_string();
    assert!(
        verbose.lines().count() > 10,
        "--verbose has the full report"
    );
}

#[test]
fn missing_and_foreign_libraries_are_clear_errors() {
    let mut registry = Registry::with_builtins();
    let e = registry
        .load_library(std::path::Path::new("/nonexistent/libnothing.so"), false)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/nonexistent/libnothing.so")
            && e.ends_with("no such file")
            && !e.contains('\n'),
        "{e}"
    );
    // A file that is not a shared library: dlopen's reason, not an empty one.
    let junk = std::env::temp_dir().join(format!("slam-not-a-library-{}.so", std::process::id()));
    std::fs::write(&junk, b"not an ELF file").unwrap();
    let e = registry.load_library(&junk, false).unwrap_err().to_string();
    std::fs::remove_file(&junk).unwrap();
    let reason = e.rsplit(": ").next().unwrap_or_default();
    assert!(
        !e.contains('\n') && reason.trim().len() > 5 && !e.trim_end().ends_with(':'),
        "{e}"
    );
    let search = slam_host::SearchPath {
        dirs: vec![std::env::temp_dir()],
    };
    let e = registry
        .load_named("no_such_plugin", &search, false)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no_such_plugin") && e.contains("not found"),
        "{e}"
    );
}

/// A chain's steps are ordinary stages: one from a plugin library, named by path in its
/// `[[scan_matcher.steps]]` table, runs as the same code linked statically does, and the whole
/// chain passes the ABI adapters unchanged.
#[test]
fn a_chain_step_from_a_plugin_library_matches_the_same_code_linked_statically() {
    let lib = example_library();
    let (log, _) = simulate("office", 5, Some(120));
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("chain.toml");
    std::fs::write(
        &file,
        format!(
            "extends = \"{}\"\n[scan_matcher]\nplugin = \"chain\"\n\n[[scan_matcher.steps]]\nplugin = \"example_window_search\"\nlibrary = \"{}\"\nwindow_xy = 0.06\nwindow_theta = 0.03\n\n[[scan_matcher.steps]]\nplugin = \"monte_carlo\"\nsigma_xy = 0.02\n",
            pipeline("tinyslam.toml").display(),
            lib.display()
        ),
    )
    .unwrap();
    let (pd, dynamic) = slam_tests::resolve(&file, &[]).unwrap();
    assert!(matches!(
        dynamic.origin(slam_core::StageKind::ScanMatcher, "example_window_search"),
        Some(PluginOrigin::Library(_))
    ));
    let mut fixed = Registry::with_builtins();
    for f in matcher_example::plugins() {
        fixed.add(f, PluginOrigin::Builtin).unwrap();
    }
    let ps = tinyslam_with(
        &fixed,
        &[
            "scan_matcher.plugin=chain",
            "scan_matcher.steps.0.plugin=example_window_search",
            "scan_matcher.steps.0.window_xy=0.06",
            "scan_matcher.steps.0.window_theta=0.03",
            "scan_matcher.steps.1.plugin=monte_carlo",
            "scan_matcher.steps.1.sigma_xy=0.02",
        ]
        .map(String::from),
    );
    let run = |p: &slam_pipeline::ResolvedPipeline,
               r: &Registry,
               wrap: fn(slam_core::Stage) -> slam_core::Stage| {
        slam_engine::run(&log, &mut build(p, r, 2, wrap).unwrap(), None).unwrap()
    };
    let a = run(&pd, &dynamic, |s| s);
    let b = run(&ps, &fixed, |s| s);
    let c = run(&ps, &fixed, slam_abi::import::round_trip);
    assert!(
        same_bits(&a.trajectory, &b.trajectory),
        "dlopen'ed and static step disagree"
    );
    assert!(
        same_bits(&b.trajectory, &c.trajectory),
        "the chain through the ABI adapters differs"
    );
}

#[test]
fn a_failing_step_of_a_chain_is_an_error_naming_the_step_and_its_plugin() {
    let mut registry = Registry::with_builtins();
    registry.load_library(&example_library(), false).unwrap();
    let (log, _) = simulate("office", 1, Some(40));
    for mode in ["panic", "error"] {
        let p = tinyslam_with(
            &registry,
            &[
                "scan_matcher.plugin=chain".to_owned(),
                "scan_matcher.steps.0.plugin=monte_carlo".to_owned(),
                "scan_matcher.steps.1.plugin=example_faulty".to_owned(),
                "scan_matcher.steps.1.on_call=3".to_owned(),
                format!("scan_matcher.steps.1.mode={mode}"),
            ],
        );
        let mut stages = build(&p, &registry, 0, |s| s).unwrap();
        let e = slam_engine::run(&log, &mut stages, None)
            .expect_err("the faulty step fails the run")
            .to_string();
        assert!(
            e.contains("scan matcher plugin `chain`")
                && e.contains("steps.1 (`example_faulty`)")
                && e.contains("on call 3"),
            "{mode}: {e}"
        );
    }
}

// ---------------------------------------------------------------- loop closure across the ABI

static LIBRARY_SEARCHES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// `branch_and_bound`, counting the clouds it is asked to match: proves that a store in a
/// library calls the search its pipeline names, in the host.
struct CountingSearch(matcher_branch_and_bound::BranchAndBoundMatcher);

impl slam_core::stages::ScanMatcher for CountingSearch {
    fn match_scan(
        &self,
        scan: &slam_core::ScanView<'_>,
        map: &slam_core::grid::GridView<'_>,
        guess: &slam_core::Pose2,
        ctx: &slam_core::stages::MatchContext,
    ) -> slam_core::Result<slam_core::stages::MatchResult> {
        self.0.match_scan(scan, map, guess, ctx)
    }
    fn prepare(
        &self,
        map: &slam_core::grid::GridView<'_>,
    ) -> slam_core::Result<Option<slam_core::stages::PreparedMap>> {
        self.0.prepare(map)
    }
    fn match_cloud(
        &self,
        cloud: &[slam_core::stages::CloudPoint],
        map: &slam_core::grid::GridView<'_>,
        prepared: Option<&slam_core::stages::PreparedMap>,
        guess: &slam_core::Pose2,
        ctx: &slam_core::stages::MatchContext,
    ) -> slam_core::Result<slam_core::stages::MatchResult> {
        LIBRARY_SEARCHES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.0.match_cloud(cloud, map, prepared, guess, ctx)
    }
}

/// Cartographer with small submaps (the loop closure runs within a short log), its map store
/// `store` with the shipped store's keys, and `search` as the loop closure's search.
fn cartographer_with_store(
    registry: &Registry,
    store: &str,
    search: &str,
) -> slam_pipeline::ResolvedPipeline {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.toml");
    std::fs::write(
        &file,
        format!(
            "extends = \"{}\"\n[map_store]\nplugin = \"{store}\"\nresolution = 0.05\n\
             num_range_data = 20\noptimize_every_n_nodes = 90\nodometry_translation_weight = 0.0\n\
             odometry_rotation_weight = 0.0\n",
            pipeline("cartographer.toml").display()
        ),
    )
    .unwrap();
    let mut doc = PipelineDoc::load(&file).unwrap();
    for o in [
        "scan_matcher.use_online_correlative_scan_matching=false".to_owned(),
        format!("loop_closure.steps.0.plugin={search}"),
    ] {
        doc.apply_override(&o).unwrap();
    }
    resolve(&doc, registry).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn a_map_store_behind_the_abi_takes_the_loop_closure_and_runs_the_same() {
    let (log, _) = simulate("loop", 6, Some(600));
    let registry = Registry::with_builtins();
    let p = cartographer_with_store(&registry, "submap_graph", "branch_and_bound");
    let mut native = build(&p, &registry, 3, |s| s).unwrap();
    let mut via_abi = build(&p, &registry, 3, slam_abi::import::round_trip).unwrap();
    let a = slam_engine::run(&log, &mut native, None).unwrap();
    let b = slam_engine::run(&log, &mut via_abi, None).unwrap();
    let pairs = slam_tests::store_stat(&a, "candidate_pairs_matched");
    assert!(pairs > 10.0, "the loop closure ran: {pairs} pairs");
    assert!(slam_tests::same_run(&a, &b));
}

#[test]
fn a_map_store_from_a_library_runs_the_loop_closure_its_pipeline_names() {
    let lib = build_cdylib("submaps-example-dylib", "slam_submaps_example");
    let mut registry = Registry::with_builtins();
    let names = registry.load_library(&lib, false).unwrap();
    assert_eq!(names, vec!["library_submap_graph".to_owned()]);
    registry
        .add(
            slam_core::factory::<matcher_branch_and_bound::BranchAndBoundParams>(
                slam_core::StageKind::ScanMatcher,
                "counting_search",
                "1",
                "branch_and_bound, counting the clouds it matches",
                |p, _| {
                    Ok(slam_core::Stage::ScanMatcher(Box::new(CountingSearch(
                        matcher_branch_and_bound::BranchAndBoundMatcher::new(p)?,
                    ))))
                },
            ),
            PluginOrigin::Builtin,
        )
        .unwrap();
    let (log, _) = simulate("loop", 6, Some(600));
    let run = |store: &str| {
        let p = cartographer_with_store(&registry, store, "counting_search");
        let mut stages = build(&p, &registry, 3, |s| s).unwrap();
        let before = LIBRARY_SEARCHES.load(std::sync::atomic::Ordering::Relaxed);
        let out = slam_engine::run(&log, &mut stages, None).unwrap();
        let searches = LIBRARY_SEARCHES.load(std::sync::atomic::Ordering::Relaxed) - before;
        (out, searches)
    };
    let (library, searches) = run("library_submap_graph");
    let pairs = slam_tests::store_stat(&library, "candidate_pairs_matched");
    assert!(pairs > 10.0, "the library's store searched: {pairs} pairs");
    assert_eq!(
        searches as f64, pairs,
        "every pair through the pipeline's search"
    );
    let (builtin, _) = run("submap_graph");
    assert!(
        slam_tests::same_run(&library, &builtin),
        "the same store, loaded or built in, makes the same run"
    );
}
