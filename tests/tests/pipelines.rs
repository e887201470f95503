//! Every shipped pipeline validates and builds; strict parsing reports located errors.

use slam_tests::{pipeline, repo_root, resolve};

fn pipeline_files() -> Vec<std::path::PathBuf> {
    let mut files = Vec::new();
    let mut dirs = vec![repo_root().join("pipelines")];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|x| x == "toml") {
                files.push(p);
            }
        }
    }
    files.sort();
    files
}

/// Sweep specs and fault files live under `pipelines/` too, but are not pipelines.
fn is_sweep(p: &std::path::Path) -> bool {
    p.components()
        .any(|c| c.as_os_str() == "sweeps" || c.as_os_str() == "faults")
}

#[test]
fn every_shipped_pipeline_validates_and_builds() {
    let files: Vec<_> = pipeline_files()
        .into_iter()
        .filter(|p| !is_sweep(p))
        .collect();
    assert!(files.len() >= 3, "{files:?}");
    for f in files {
        let (p, registry) = resolve(&f, &[]).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        slam_tests::build(&p, &registry, 0, |s| s)
            .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
    }
}

#[test]
fn resolved_pipeline_round_trips_through_toml() {
    let (p, _) = resolve(
        &pipeline("tinyslam-improved.toml"),
        &["scan_matcher.sigma_xy=0.05"],
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("resolved.toml");
    std::fs::write(&f, p.to_toml_string()).unwrap();
    let (again, _) = resolve(&f, &[]).unwrap();
    assert_eq!(again.stages, p.stages);
    assert_eq!(again.name, p.name);
}

#[test]
fn strict_errors_name_file_line_and_valid_keys() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("typo.toml");
    std::fs::write(
        &f,
        format!(
            "extends = \"{}\"\n\n[scan_matcher]\nsigma_xyz = 0.1\n",
            pipeline("tinyslam.toml").display()
        ),
    )
    .unwrap();
    let e = resolve(&f, &[]).unwrap_err();
    assert!(e.contains("typo.toml:4:1: unknown key `sigma_xyz`"), "{e}");
    assert!(e.contains("valid keys:") && e.contains("sigma_xy"), "{e}");

    let e = resolve(&pipeline("tinyslam.toml"), &["map_store.resolution=5.0"]).unwrap_err();
    assert!(
        e.contains("--set map_store.resolution=5.0") && e.contains("out of range"),
        "{e}"
    );
    let e = resolve(
        &pipeline("tinyslam.toml"),
        &["scan_matcher.max_failures=\"many\""],
    )
    .unwrap_err();
    assert!(e.contains("expected integer, found string"), "{e}");
    let e = resolve(
        &pipeline("tinyslam.toml"),
        &["scan_matcher.plugin=nonexistent"],
    )
    .unwrap_err();
    assert!(
        e.contains("unknown scan matcher plugin `nonexistent`; available:")
            && e.contains("monte_carlo"),
        "{e}"
    );
}
