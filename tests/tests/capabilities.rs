//! Combinations of plugins that run but degenerate are caught before a run: each
//! compatibility rule of docs/compatibility.md on the built-in plugins, the warning about
//! parameters a derived pipeline's plugin switch drops, and the shipped pipelines, which pass
//! without warnings but for the one docs/hybrids.md explains.

use slam_core::StageKind;
use slam_core::capabilities::{Capability, rule_names};
use slam_host::Registry;
use slam_tests::{pipeline, repo_root, resolve};

/// The warnings of a pipeline with overrides; panics if it does not resolve.
fn warnings(file: &std::path::Path, overrides: &[&str]) -> Vec<String> {
    resolve(file, overrides)
        .unwrap_or_else(|e| panic!("{}: {e}", file.display()))
        .0
        .warnings
}

/// The one warning of a pipeline, which must name `rule` and every plugin in `names`.
fn one_warning(base: &str, overrides: &[&str], rule: &str, names: &[&str]) -> String {
    let w = warnings(&pipeline(base), overrides);
    assert_eq!(w.len(), 1, "{base} {overrides:?}: {w:?}");
    let w = w.into_iter().next().unwrap();
    assert!(
        w.ends_with(&format!("({rule})")) && !w.contains('\n'),
        "{rule}: {w}"
    );
    for n in names {
        assert!(w.contains(n), "names {n}: {w}");
    }
    w
}

#[test]
fn a_particle_store_behind_a_deterministic_tracker_is_warned_about() {
    // 30 identical particles: the result of one, twenty times slower.
    let w = one_warning(
        "gmapping.toml",
        &["tracker.plugin=odometry"],
        "identical-hypotheses",
        &["map store plugin `particles`", "tracker plugin `odometry`"],
    );
    assert!(w.contains("copies of one another"), "{w}");
}

#[test]
fn a_single_hypothesis_store_with_a_real_optimizer_is_warned_about() {
    // tinySLAM's store submits no pose graph: the optimizer is never called.
    for optimizer in ["sparse_pose_adjustment", "sdp_relaxation"] {
        let set = format!("optimizer.plugin={optimizer}");
        let w = one_warning(
            "tinyslam.toml",
            &[set.as_str()],
            "optimizer-without-graphs",
            &[
                &format!("optimizer plugin `{optimizer}`"),
                "map store plugin `single`",
            ],
        );
        assert!(w.contains("0 optimisations"), "{w}");
    }
    // The no-op optimizer, or a store that submits graphs, says nothing.
    assert!(warnings(&pipeline("tinyslam.toml"), &[]).is_empty());
    assert!(warnings(&pipeline("hybrids/tinyslam-loops.toml"), &[]).is_empty());
}

#[test]
fn a_particle_store_with_a_matcher_without_likelihood_is_warned_about() {
    // Equal weights: never resampled.
    for matcher in ["least_squares", "monte_carlo", "none"] {
        let set = format!("scan_matcher.plugin={matcher}");
        let w = one_warning(
            "gmapping.toml",
            &[set.as_str()],
            "unweighted-hypotheses",
            &[
                "map store plugin `particles`",
                &format!("scan matcher plugin `{matcher}`"),
            ],
        );
        assert!(w.contains("never resampled"), "{w}");
    }
    // The particle graphs are weighed by their loop closures too: not degenerate.
    assert!(
        warnings(
            &pipeline("hybrids/particle-submap-graphs.toml"),
            &["scan_matcher.plugin=least_squares"],
        )
        .is_empty()
    );
}

#[test]
fn a_sampling_tracker_in_front_of_one_hypothesis_is_warned_about() {
    one_warning(
        "tinyslam.toml",
        &["tracker.plugin=sampled_odometry"],
        "sampled-single-hypothesis",
        &[
            "tracker plugin `sampled_odometry`",
            "map store plugin `single`",
        ],
    );
}

#[test]
fn every_builtin_plugin_of_a_judged_stage_declares_what_the_rules_read() {
    let registry = Registry::with_builtins();
    for (info, _) in registry.plugins() {
        // A chain's capabilities are its steps' (slam_pipeline's `chain_capabilities`).
        if info.kind == StageKind::ScanMatcher && info.name == slam_pipeline::CHAIN {
            continue;
        }
        for c in Capability::ALL
            .into_iter()
            .filter(|c| c.kind() == info.kind)
        {
            assert!(
                info.capabilities.get(c).is_some(),
                "{} plugin `{}` does not declare `{c}`",
                info.kind,
                info.name
            );
        }
    }
    assert_eq!(rule_names().len(), 4);
}

#[test]
fn shipped_pipelines_pass_without_warnings_but_the_documented_one() {
    let mut files = Vec::new();
    for dir in ["pipelines", "pipelines/hybrids"] {
        for e in std::fs::read_dir(repo_root().join(dir)).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                files.push(p);
            }
        }
    }
    files.sort();
    assert!(files.len() >= 11, "{files:?}");
    for f in &files {
        let w = warnings(f, &[]);
        if f.ends_with("hybrids/gmapping-least-squares.toml") {
            // What this hybrid measures: GMapping's particles without a likelihood to weigh
            // them by (docs/hybrids.md, docs/compatibility.md).
            assert!(
                w.len() == 1 && w[0].ends_with("(unweighted-hypotheses)"),
                "{}: {w:?}",
                f.display()
            );
        } else {
            assert!(w.is_empty(), "{}: {w:?}", f.display());
        }
    }
}

/// A derived pipeline in a temporary directory that extends `base` with `text`.
fn derived(base: &str, text: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("derived.toml");
    std::fs::write(
        &file,
        format!(
            "extends = \"{}\"\n{text}",
            pipeline(base).display().to_string().replace('\\', "/")
        ),
    )
    .unwrap();
    (dir, file)
}

#[test]
fn a_plugin_switch_that_drops_keys_the_new_plugin_takes_says_which() {
    // tinySLAM sets [map_store] resolution = 0.05 for `single`; `submap_graph` takes a
    // resolution too, and would silently get its own default.
    let (_d, file) = derived(
        "tinyslam.toml",
        "[map_store]\nplugin = \"submap_graph\"\n[optimizer]\nplugin = \"sparse_pose_adjustment\"\n",
    );
    let (p, _) = resolve(&file, &[]).unwrap();
    assert_eq!(p.warnings.len(), 1, "{:?}", p.warnings);
    let w = &p.warnings[0];
    assert!(
        w.starts_with(&format!(
            "{}:3:10: [map_store] switches plugin `single` to `submap_graph`",
            file.display()
        )) && w.contains("resolution = 0.05 (set at ")
            && w.contains("tinyslam.toml")
            && w.contains("`submap_graph` now has its default")
            && !w.contains('\n'),
        "{w}"
    );
    // Set again in the derived table: nothing is lost, nothing said.
    let (_d, file) = derived(
        "tinyslam.toml",
        "[map_store]\nplugin = \"submap_graph\"\nresolution = 0.05\n[optimizer]\nplugin = \"sparse_pose_adjustment\"\n",
    );
    assert!(warnings(&file, &[]).is_empty());
    // Keys the new plugin does not take could not apply: a note (shown with --verbose).
    let (_d, file) = derived("tinyslam.toml", "[scan_matcher]\nplugin = \"none\"\n");
    let (p, _) = resolve(&file, &[]).unwrap();
    assert!(p.warnings.is_empty(), "{:?}", p.warnings);
    assert_eq!(p.notes.len(), 1, "{:?}", p.notes);
    assert!(
        p.notes[0].contains("drops what was set for `monte_carlo` that `none` does not take: max_failures, sigma_theta, sigma_xy"),
        "{}",
        p.notes[0]
    );
    // A switch on the command line is a switch too.
    let w = warnings(
        &pipeline("gmapping.toml"),
        &["cell_model.plugin=probability_odds"],
    );
    assert!(
        w.len() == 1
            && w[0].starts_with("--set cell_model.plugin=probability_odds: [cell_model] switches plugin `hit_mean` to `probability_odds`")
            && w[0].contains("max_range = 0.0"),
        "{w:?}"
    );
}

#[test]
fn a_chain_reports_a_likelihood_when_one_of_its_steps_does() {
    // Only GMapping's hill climber computes a scan likelihood: a chain ending in least squares
    // leaves the particles unweighted, a chain refined by the hill climber weights them.
    let unweighted = [
        "scan_matcher.plugin=chain",
        "scan_matcher.steps.0.plugin=correlative",
        "scan_matcher.steps.1.plugin=least_squares",
    ];
    one_warning(
        "gmapping.toml",
        &unweighted,
        "unweighted-hypotheses",
        &["map store plugin `particles`"],
    );
    let weighted = [
        "scan_matcher.plugin=chain",
        "scan_matcher.steps.0.plugin=correlative",
        "scan_matcher.steps.1.plugin=gmapping_hill_climb",
    ];
    let w = warnings(&pipeline("gmapping.toml"), &weighted);
    assert!(
        !w.iter().any(|w| w.contains("unweighted-hypotheses")),
        "{w:?}"
    );
}
