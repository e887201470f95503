//! Helpers shared by the end-to-end tests: locating the repository's pipelines, running a
//! pipeline on a log in process, and building plugin libraries.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use slam_core::{Stage, StampedPose};
use slam_engine::{RunOutput, Stages};
use slam_host::{Registry, SearchPath, load_pipeline};
use slam_io::Log;

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A file in `pipelines/`.
pub fn pipeline(name: &str) -> PathBuf {
    repo_root().join("pipelines").join(name)
}

/// Resolves a pipeline with overrides against the built-ins (and any library it names).
pub fn resolve(
    pipeline: &Path,
    overrides: &[&str],
) -> Result<(slam_pipeline::ResolvedPipeline, Registry), String> {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    load_pipeline(pipeline, &overrides, &SearchPath::standard(&[]), false)
        .map_err(|e| e.to_string())
}

/// Builds the stages of a resolved pipeline as `slam run` does ([`slam_host::build_stages_with`]:
/// host keys, `[optimizer] certify` and `fallback` included), passing each through `wrap` (e.g.
/// the ABI round trip). Whether they fit together is left to the caller (and the engine).
pub fn build(
    p: &slam_pipeline::ResolvedPipeline,
    registry: &Registry,
    seed: u64,
    wrap: impl Fn(Stage) -> Stage,
) -> Result<Stages, String> {
    slam_host::build_stages_with(p, registry, seed, wrap)
}

/// Runs a pipeline file on a log, in process.
pub fn run(pipeline: &Path, overrides: &[&str], log: &Log, seed: u64) -> Result<RunOutput, String> {
    let (p, registry) = resolve(pipeline, overrides)?;
    let mut stages = build(&p, &registry, seed, |s| s)?;
    slam_engine::run(log, &mut stages, None).map_err(|e| e.to_string())
}

/// Runs `f` on a rayon pool of `threads` threads: what thread-count independence is tested
/// with.
pub fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool")
        .install(f)
}

/// Whether two runs are the same to the bit: both trajectories and the store's statistics.
pub fn same_run(a: &RunOutput, b: &RunOutput) -> bool {
    same_bits(&a.trajectory, &b.trajectory)
        && same_bits(&a.trajectory_online, &b.trajectory_online)
        && a.store_stats == b.store_stats
}

/// A map store statistic of a run (`run.json`'s `map_store_stats`); panics when it is missing.
pub fn store_stat(out: &RunOutput, name: &str) -> f64 {
    out.store_stats
        .iter()
        .find(|(k, _)| k == name)
        .map(|(_, v)| *v)
        .unwrap_or_else(|| panic!("store stat {name} missing"))
}

/// A built-in world's waypoint path driven `passes` times over (its path ends where it
/// starts), simulated with `seed`: the log and its ground truth.
pub fn simulate_passes(world: &str, passes: usize, seed: u64) -> (Log, Vec<StampedPose>) {
    let path = slam_sim::World::builtin(world)
        .expect("a built-in world")
        .path;
    let mut waypoints = path.clone();
    for _ in 1..passes {
        waypoints.extend_from_slice(&path[1..]);
    }
    let cfg = slam_sim::SimConfig {
        world: world.to_owned(),
        waypoints,
        seed,
        ..Default::default()
    };
    let out = slam_sim::simulate(&cfg).expect("the built-in worlds simulate");
    (out.log, out.ground_truth)
}

/// A simulated run of a built-in world, truncated to `max_scans`.
pub fn simulate(world: &str, seed: u64, max_scans: Option<usize>) -> (Log, Vec<StampedPose>) {
    let cfg = slam_sim::SimConfig {
        world: world.to_owned(),
        seed,
        ..Default::default()
    };
    let out = slam_sim::simulate(&cfg).expect("the built-in worlds simulate");
    let mut log = out.log;
    let mut gt = out.ground_truth;
    if let Some(n) = max_scans {
        log.scans.truncate(n);
        gt.truncate(n);
    }
    (log, gt)
}

/// ATE RMSE (m) of a trajectory against ground truth, after rigid alignment.
pub fn ate_rmse(gt: &[StampedPose], est: &[StampedPose]) -> f64 {
    slam_eval::evaluate_ate(gt, est, &slam_eval::AteOptions::default())
        .expect("trajectories associate")
        .translation
        .rmse
}

/// Bit-level equality of two trajectories.
pub fn same_bits(a: &[StampedPose], b: &[StampedPose]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(p, q)| {
            p.stamp.to_bits() == q.stamp.to_bits()
                && p.pose.x.to_bits() == q.pose.x.to_bits()
                && p.pose.y.to_bits() == q.pose.y.to_bits()
                && p.pose.theta.to_bits() == q.pose.theta.to_bits()
        })
}

static CARGO_BUILD: Mutex<()> = Mutex::new(());

/// Builds a workspace cdylib package with the same profile as the running test and returns
/// the library's path. Cargo has no artifact dependencies on stable, so the test builds the
/// plugin itself; the outer cargo has released its lock while tests run.
pub fn build_cdylib(package: &str, lib_name: &str) -> PathBuf {
    let _guard = CARGO_BUILD.lock().unwrap_or_else(|e| e.into_inner());
    // target/<profile>/deps/<test binary>
    let exe = std::env::current_exe().expect("test binary path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf();
    let target_dir = profile_dir.parent().expect("target dir").to_path_buf();
    let mut cmd = std::process::Command::new(env!("CARGO"));
    cmd.args(["build", "--quiet", "-p", package])
        .arg("--target-dir")
        .arg(&target_dir)
        .current_dir(repo_root());
    if profile_dir.ends_with("release") {
        cmd.arg("--release");
    }
    let status = cmd.status().expect("cargo runs");
    assert!(status.success(), "building {package} failed");
    let path = profile_dir.join(slam_host::library_file_name(lib_name));
    assert!(path.exists(), "{} was not built", path.display());
    path
}

/// Builds a cargo project outside the workspace (a test fixture with its own `[workspace]`)
/// into its own target directory and returns `target/debug/<lib>`.
pub fn build_fixture_cdylib(manifest_dir: &Path, lib_name: &str, target_dir: &Path) -> PathBuf {
    let _guard = CARGO_BUILD.lock().unwrap_or_else(|e| e.into_inner());
    let status = std::process::Command::new(env!("CARGO"))
        .args(["build", "--quiet", "--offline"])
        .arg("--target-dir")
        .arg(target_dir)
        // The fixtures are loaded, never debugged: without debug information their build
        // (abi_stable and slam-core's dependencies included) takes a fraction of the disk.
        .env("CARGO_PROFILE_DEV_DEBUG", "0")
        .current_dir(manifest_dir)
        .status()
        .expect("cargo runs");
    assert!(
        status.success(),
        "building fixture {} failed",
        manifest_dir.display()
    );
    target_dir
        .join("debug")
        .join(slam_host::library_file_name(lib_name))
}

/// Builds the plugin of `tests/fixtures/core-variant` against copies of slam-core and
/// slam-abi in which `edit` changed slam-core (`edit(path in the crate, text) -> text`, e.g.
/// another `TILE_SHIFT`), and returns the library, copied to a path of its own.
///
/// The copies form a workspace in `target/fixtures/core-<variant>/` that shares the target
/// directory of the other fixtures (`target/fixtures`), so abi_stable and slam-core's
/// dependencies are built once for all of them; files are rewritten only when their text
/// changes, so a second run rebuilds nothing.
pub fn build_against_core_variant(variant: &str, edit: impl Fn(&str, String) -> String) -> PathBuf {
    let root = repo_root();
    let target = root.join("target").join("fixtures");
    let ws = target.join(format!("core-{variant}"));
    let sync = |dst: &Path, text: &str| {
        if std::fs::read_to_string(dst).ok().as_deref() != Some(text) {
            std::fs::create_dir_all(dst.parent().expect("a parent")).expect("fixture directory");
            std::fs::write(dst, text).expect("fixture file");
        }
    };
    fn files(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).expect("readable crate directory") {
            let p = e.expect("directory entry").path();
            if p.is_dir() {
                files(&p, out);
            } else {
                out.push(p);
            }
        }
    }
    for (krate, edited) in [("slam-core", true), ("slam-abi", false)] {
        let src = root.join("framework").join(krate);
        let mut all = Vec::new();
        files(&src, &mut all);
        for f in all {
            let rel = f.strip_prefix(&src).expect("inside the crate");
            let text = std::fs::read_to_string(&f).expect("a text file");
            let text = if edited {
                edit(&rel.to_string_lossy(), text)
            } else {
                text
            };
            sync(&ws.join(krate).join(rel), &text);
        }
    }
    let fixture = root.join("tests/fixtures/core-variant");
    for rel in ["Cargo.toml", "src/lib.rs"] {
        let text = std::fs::read_to_string(fixture.join(rel)).expect("fixture source");
        sync(&ws.join("plugin").join(rel), &text);
    }
    // The workspace: the main one's package fields and registry dependencies (same versions,
    // from its Cargo.lock, so `--offline` finds them), the two copies by path.
    let main: toml::Table = std::fs::read_to_string(root.join("Cargo.toml"))
        .expect("workspace manifest")
        .parse()
        .expect("workspace manifest is TOML");
    let main_ws = main["workspace"].as_table().expect("[workspace]");
    let mut deps = toml::Table::new();
    for (name, spec) in main_ws["dependencies"]
        .as_table()
        .expect("[workspace.dependencies]")
    {
        if spec.get("path").is_none() {
            deps.insert(name.clone(), spec.clone());
        }
    }
    for krate in ["slam-core", "slam-abi"] {
        let mut t = toml::Table::new();
        t.insert("path".into(), krate.into());
        deps.insert(krate.into(), t.into());
    }
    let mut w = toml::Table::new();
    w.insert("resolver".into(), "3".into());
    w.insert(
        "members".into(),
        toml::Value::Array(vec!["slam-core".into(), "slam-abi".into(), "plugin".into()]),
    );
    w.insert("package".into(), main_ws["package"].clone());
    w.insert("dependencies".into(), deps.into());
    let mut manifest = toml::Table::new();
    manifest.insert("workspace".into(), w.into());
    sync(
        &ws.join("Cargo.toml"),
        &format!(
            "# Generated by slam_tests::build_against_core_variant.\n{}",
            toml::to_string(&manifest).expect("a manifest")
        ),
    );
    if !ws.join("Cargo.lock").exists() {
        std::fs::copy(root.join("Cargo.lock"), ws.join("Cargo.lock")).expect("lock file");
    }
    let _guard = CARGO_BUILD.lock().unwrap_or_else(|e| e.into_inner());
    let status = std::process::Command::new(env!("CARGO"))
        .args(["build", "--quiet", "--offline", "-p", "core-variant-plugin"])
        .arg("--target-dir")
        .arg(&target)
        .env("CARGO_PROFILE_DEV_DEBUG", "0")
        .current_dir(&ws)
        .status()
        .expect("cargo runs");
    assert!(status.success(), "building the {variant} fixture failed");
    // Every variant builds the same file name into the shared target directory: a copy of
    // its own keeps one test from loading another's.
    let name = slam_host::library_file_name("core_variant_plugin");
    let lib = ws.join(&name);
    std::fs::copy(target.join("debug").join(&name), &lib).expect("copy of the library");
    lib
}

/// Bit-level equality of two maps (unknown cells are NaN, which `==` never matches).
pub fn same_map(a: &Option<slam_core::grid::Raster>, b: &Option<slam_core::grid::Raster>) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(a), Some(b)) => {
            (
                a.width,
                a.height,
                a.origin_x.to_bits(),
                a.origin_y.to_bits(),
            ) == (
                b.width,
                b.height,
                b.origin_x.to_bits(),
                b.origin_y.to_bits(),
            ) && a
                .cells
                .iter()
                .zip(&b.cells)
                .all(|(x, y)| x.to_bits() == y.to_bits())
        }
        _ => false,
    }
}
