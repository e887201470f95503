//! The hot paths against regressions of more than 10 %, by instruction count rather than
//! time: the same binary on the same input executes the same instructions to within a few
//! hundred in a billion, whatever the machine's load, where timings on a shared 2-core
//! machine move by a third (docs/performance.md). Each shipped system runs a short simulated
//! drive under callgrind, counting only inside the stage calls that take the time (matching,
//! loop-closure matching and preparation, cell insertion, optimisation), on one thread.
//!
//! The counts are compared with `hot-paths.toml` beside this file; after an intended change
//! (faster, or a deliberate cost) write it again with
//! `SLAM_HOT_PATHS_WRITE=1 cargo test --release -p slam-cli --test hot_paths`.

use std::path::PathBuf;
use std::process::Command;

mod common;
use common::repo;

/// A count may grow by this much over the baseline before the test fails.
const TOLERANCE: f64 = 0.10;

/// Stage calls whose instructions are counted (callgrind's demangled names).
const HOT: [&str; 5] = [
    "*as slam_core::stages::ScanMatcher>::match_scan",
    "*as slam_core::stages::ScanMatcher>::match_cloud",
    "*as slam_core::stages::ScanMatcher>::prepare",
    "*as slam_core::stages::CellModel>::integrate",
    "*as slam_core::stages::Optimizer>::optimize",
];

fn baseline_file() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/hot-paths.toml")
}

/// Whether valgrind runs here; under CI its absence is a failure (`.ci/run` installs it).
fn valgrind_available() -> bool {
    let ok = Command::new("valgrind")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "valgrind is not installed: the hot-path gate cannot run (apt-get install valgrind)"
        );
        eprintln!("valgrind is not installed: hot-path instruction counts not checked");
    }
    ok
}

/// Instructions executed inside the hot stage calls of `pipeline` on `scans` scans of the
/// simulated office with `sets`.
fn hot_instructions(pipeline: &str, scans: usize, sets: &[&str]) -> u64 {
    let out = tempfile::tempdir().unwrap();
    let mut cmd = Command::new("valgrind");
    cmd.args(["--tool=callgrind", "--callgrind-out-file=/dev/null"]);
    for f in HOT {
        cmd.arg(format!("--toggle-collect={f}"));
    }
    cmd.arg(env!("CARGO_BIN_EXE_slam"))
        .arg("run")
        .arg(repo().join("pipelines").join(pipeline))
        .args(["--max-scans", &scans.to_string(), "--quiet", "--out"])
        .arg(out.path())
        .env("RAYON_NUM_THREADS", "1");
    for s in sets {
        cmd.args(["--set", s]);
    }
    let o = cmd.output().expect("valgrind runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success(),
        "{pipeline} under callgrind failed:\n{err}"
    );
    err.lines()
        .find_map(|l| {
            let rest = l.split("Collected :").nth(1)?;
            rest.trim().parse().ok()
        })
        .unwrap_or_else(|| panic!("no instruction count in callgrind's output:\n{err}"))
}

fn check(name: &str, pipeline: &str, scans: usize, sets: &[&str]) {
    if !valgrind_available() {
        return;
    }
    let count = hot_instructions(pipeline, scans, sets);
    let file = baseline_file();
    let text = std::fs::read_to_string(&file).unwrap_or_default();
    let mut table: toml::Table = text.parse().expect("hot-paths.toml is TOML");
    if std::env::var_os("SLAM_HOT_PATHS_WRITE").is_some() {
        // One test per system writes its own key; they run in one process, so serialise.
        static WRITE: std::sync::Mutex<()> = std::sync::Mutex::new(());
        let _guard = WRITE.lock().unwrap();
        let text = std::fs::read_to_string(&file).unwrap_or_default();
        let mut table: toml::Table = text.parse().expect("hot-paths.toml is TOML");
        table.insert(name.into(), toml::Value::Integer(count as i64));
        let mut body = String::from(
            "# Instructions inside the hot stage calls (framework/slam-cli/tests/hot_paths.rs).\n\
             # Rewrite: SLAM_HOT_PATHS_WRITE=1 cargo test --release -p slam-cli --test hot_paths\n",
        );
        body.push_str(&toml::to_string(&table).unwrap());
        std::fs::write(&file, body).unwrap();
        eprintln!("{name}: {count} instructions written to {}", file.display());
        return;
    }
    let base = table
        .remove(name)
        .and_then(|v| v.as_integer())
        .unwrap_or_else(|| {
            panic!(
                "{} has no `{name}`: write it (see the file's header)",
                file.display()
            )
        }) as f64;
    let ratio = count as f64 / base;
    eprintln!(
        "{name}: {count} instructions, {:+.1} % against the baseline",
        100.0 * (ratio - 1.0)
    );
    assert!(
        ratio <= 1.0 + TOLERANCE,
        "{name}: the hot paths execute {:+.1} % more instructions than hot-paths.toml's {base} \
         ({count}); if the cost is intended, rewrite the baseline (see its header)",
        100.0 * (ratio - 1.0)
    );
    if ratio < 1.0 - TOLERANCE {
        eprintln!(
            "{name}: {:.1} % fewer instructions than the baseline: rewrite it so that the gate \
             guards the new figure",
            100.0 * (1.0 - ratio)
        );
    }
}

#[test]
fn tinyslam_hot_paths_stay_within_ten_percent() {
    check("tinyslam", "tinyslam.toml", 40, &[]);
}

#[test]
fn gmapping_hot_paths_stay_within_ten_percent() {
    check("gmapping", "gmapping.toml", 100, &["map_store.particles=4"]);
}

#[test]
fn cartographer_hot_paths_stay_within_ten_percent() {
    // Small submaps, so that submaps finish and the loop closure searches within the drive.
    check(
        "cartographer",
        "cartographer.toml",
        60,
        &["map_store.num_range_data=10"],
    );
}
