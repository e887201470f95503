//! `slam sweep` and `slam report` end to end, on small simulated slices.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

mod common;
use common::{repo, run, run_ok, slam};

/// 2 pipelines × 2 simulated datasets × 3 seeds, both trajectories.
fn small_sweep(dir: &Path) -> PathBuf {
    let p = repo().join("pipelines");
    let text = format!(
        r#"name = "small"
seeds = [1, 2, 3]
trajectories = ["offline", "online"]

[[pipeline]]
file = "{}"
label = "tinySLAM"

[[pipeline]]
file = "{}"
label = "odometry"

[[dataset]]
input = "sim:office"
max_scans = 30

[[dataset]]
input = "sim:corridor"
max_scans = 30
"#,
        p.join("tinyslam.toml").display(),
        p.join("odometry.toml").display()
    );
    let path = dir.join("small.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// results.csv without the columns that measure the machine (time, memory).
fn csv_without_resources(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("results.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| {
            slam_sweep_resource_columns()
                .iter()
                .all(|c| *c != header[i])
        })
        .collect();
    std::iter::once(header.join(","))
        .chain(lines.map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            keep.iter().map(|&i| f[i]).collect::<Vec<_>>().join(",")
        }))
        .collect()
}

fn slam_sweep_resource_columns() -> [&'static str; 4] {
    [
        "wall_seconds",
        "run_seconds",
        "seconds_per_scan",
        "peak_memory_mib",
    ]
}

fn results(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir.join("runs"))
        .map(|d| {
            d.filter_map(Result::ok)
                .map(|e| e.path().join("result.json"))
                .filter(|p| p.exists())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn sweeps_run_in_parallel_resume_after_a_kill_and_shards_merge_to_the_same_report() {
    let tmp = tempfile::tempdir().unwrap();
    let sweep = small_sweep(tmp.path());

    // One unsharded run, two jobs at a time.
    let whole = tmp.path().join("whole");
    let log = run_ok(
        slam()
            .arg("sweep")
            .arg(&sweep)
            .arg("--out")
            .arg(&whole)
            .args(["--jobs", "2"]),
    );
    assert!(log.contains("12 runs planned"), "{log}");
    let rows = csv_without_resources(&whole);
    assert_eq!(rows.len(), 1 + 12 * 2, "a row per run and trajectory");
    assert!(
        rows[1..].iter().all(|r| r.contains(",ok,")),
        "every run ok: {rows:#?}"
    );
    // Runs overlapped in time: the sweep ran them in parallel.
    let spans: Vec<(f64, f64)> = results(&whole)
        .iter()
        .map(|p| {
            let v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
            (
                v["started_at"].as_f64().unwrap(),
                v["finished_at"].as_f64().unwrap(),
            )
        })
        .collect();
    assert!(
        spans
            .iter()
            .enumerate()
            .any(|(i, a)| spans[i + 1..].iter().any(|b| a.0 < b.1 && b.0 < a.1)),
        "no two runs overlapped: {spans:?}"
    );
    let report = std::fs::read_to_string(whole.join("report.md")).unwrap();
    assert!(
        report.contains("| sequence | length, m | tinySLAM offline | tinySLAM online | odometry offline | odometry online |"),
        "{report}"
    );
    assert!(report.contains(" ± "), "{report}");
    for f in [
        "errorbars_ate_rmse",
        "time_per_scan",
        "trajectories_office",
        "error_along_corridor",
    ] {
        for ext in ["png", "svg"] {
            let p = whole.join(format!("plots/{f}.{ext}"));
            assert!(
                std::fs::metadata(&p)
                    .map(|m| m.len() > 1000)
                    .unwrap_or(false),
                "{} missing or empty",
                p.display()
            );
        }
    }
    // A rerun of a finished sweep runs nothing.
    let log = run_ok(slam().arg("sweep").arg(&sweep).arg("--out").arg(&whole));
    assert!(log.contains("12 already finished, 0 to run"), "{log}");

    // --plan-only writes the plan and runs nothing; the report counts every planned run.
    let planned = tmp.path().join("planned");
    let log = run_ok(
        slam()
            .arg("sweep")
            .arg(&sweep)
            .arg("--out")
            .arg(&planned)
            .arg("--plan-only"),
    );
    assert!(log.contains("plan of 12 runs written"), "{log}");
    assert!(!planned.join("runs").exists(), "nothing ran");
    let log = run_ok(slam().arg("report").arg(&planned));
    assert!(
        log.contains("12 runs: 0 done") && log.contains("12 not started"),
        "{log}"
    );

    // Two shards in separate directories, merged by `slam report`.
    let (a, b, merged) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("merged"),
    );
    for (k, dir) in [(1, &a), (2, &b)] {
        let log = run_ok(slam().arg("sweep").arg(&sweep).arg("--out").arg(dir).args([
            "--shard",
            &format!("{k}/2"),
            "--jobs",
            "2",
        ]));
        assert!(log.contains("6 in shard"), "{log}");
    }
    assert_eq!(results(&a).len() + results(&b).len(), 12);
    let log = run_ok(
        slam()
            .arg("report")
            .arg(&a)
            .arg(&b)
            .arg("--out")
            .arg(&merged),
    );
    assert!(log.contains("12 done"), "{log}");
    assert_eq!(
        csv_without_resources(&merged),
        rows,
        "shards merged = unsharded"
    );

    // Killed after its first stored run, then resumed.
    let resumed = tmp.path().join("resumed");
    let mut child = slam()
        .arg("sweep")
        .arg(&sweep)
        .arg("--out")
        .arg(&resumed)
        .args(["--jobs", "2"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while results(&resumed).is_empty() {
        assert!(t0.elapsed() < Duration::from_secs(60), "no run stored");
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before: Vec<(PathBuf, String)> = results(&resumed)
        .into_iter()
        .map(|p| {
            let t = std::fs::read_to_string(&p).unwrap();
            (p, t)
        })
        .collect();
    assert!(
        before.len() < 12,
        "killed before the end ({} stored)",
        before.len()
    );
    let log = run_ok(
        slam()
            .arg("sweep")
            .arg(&sweep)
            .arg("--out")
            .arg(&resumed)
            .args(["--jobs", "2"]),
    );
    assert!(
        log.contains(&format!(
            "{} already finished, {} to run",
            before.len(),
            12 - before.len()
        )),
        "{log}"
    );
    for (p, t) in &before {
        assert_eq!(
            &std::fs::read_to_string(p).unwrap(),
            t,
            "a finished run was rerun"
        );
    }
    assert_eq!(
        csv_without_resources(&resumed),
        rows,
        "resumed = uninterrupted: nothing lost or duplicated"
    );
}

#[test]
fn a_failing_run_is_recorded_and_the_sweep_goes_on() {
    let tmp = tempfile::tempdir().unwrap();
    let sweep = tmp.path().join("ablation.toml");
    std::fs::write(
        &sweep,
        format!(
            "seeds = [1]\n[[pipeline]]\nfile = \"{}\"\nlabel = \"tinySLAM\"\n\
             [[dataset]]\ninput = \"sim:office\"\nmax_scans = 20\n\
             [params]\n\"scan_matcher.sigma_xy\" = [0.05, -1.0, 0.1]\n",
            repo().join("pipelines/tinyslam.toml").display()
        ),
    )
    .unwrap();
    // --list validates each combination and names the bad one.
    let (ok, text) = run(slam().arg("sweep").arg(&sweep).arg("--list"));
    assert!(!ok, "--list accepts an out-of-range value: {text}");
    assert!(
        text.contains("scan_matcher.sigma_xy=-1") && text.contains("sigma_xy"),
        "{text}"
    );
    let out = tmp.path().join("out");
    let log = run_ok(slam().arg("sweep").arg(&sweep).arg("--out").arg(&out));
    assert!(log.contains("FAILED"), "{log}");
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 3, "{csv}");
    assert_eq!(
        rows.iter().filter(|r| r.contains(",ok,")).count(),
        2,
        "{csv}"
    );
    let failed = rows
        .iter()
        .find(|r| r.contains(",failed,"))
        .expect("failed row");
    assert!(
        failed.contains("-1") && failed.contains("sigma_xy"),
        "{failed}"
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("## Failed runs"), "{report}");
    // One swept parameter: the comparison tables have its values as columns (the failed
    // value has no value anywhere, so no column), and no ablation table repeats them.
    assert!(
        report.contains(
            "| tinySLAM [scan_matcher.sigma_xy=0.05] | tinySLAM [scan_matcher.sigma_xy=0.1] |"
        ),
        "{report}"
    );
    assert!(!report.contains("## Ablation of"), "{report}");
    assert!(report.contains("1 failed"), "{report}");
    // Failed runs count as finished; --retry-failed runs them again (and they fail again).
    let log = run_ok(slam().arg("sweep").arg(&sweep).arg("--out").arg(&out));
    assert!(log.contains("3 already finished"), "{log}");
    let log = run_ok(
        slam()
            .arg("sweep")
            .arg(&sweep)
            .arg("--out")
            .arg(&out)
            .arg("--retry-failed"),
    );
    assert!(log.contains("2 already finished, 1 to run"), "{log}");
}

#[test]
fn bad_sweep_files_are_one_line_errors_with_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("bad.toml");
    std::fs::write(
        &path,
        "seeds = [1]\n[[pipeline]]\nfile = \"nowhere.toml\"\n[[dataset]]\ninput = \"sim\"\n",
    )
    .unwrap();
    let (ok, text) = run(slam().arg("sweep").arg(&path).arg("--list"));
    assert!(!ok);
    let line = text.trim();
    assert!(!line.contains('\n'), "one line: {line}");
    assert!(
        line.starts_with(&format!("error: {}:3:8: ", path.display()))
            && line.contains("nowhere.toml"),
        "{line}"
    );
    let (ok, text) = run(slam()
        .arg("sweep")
        .arg(repo().join("pipelines/sweeps/tinyslam-sigma-xy.toml"))
        .args(["--list", "--shard", "3/2"]));
    assert!(!ok && text.contains("--shard 3/2"), "{text}");
}

/// `--list` rows per pipeline label: (seed, overrides).
fn listed(text: &str) -> Vec<(String, String, String)> {
    text.lines()
        .filter(|l| l.matches('\t').count() == 6 && !l.starts_with("run_id\t"))
        .map(|l| {
            let f: Vec<&str> = l.split('\t').collect();
            (f[2].to_owned(), f[0].to_owned(), f[6].to_owned())
        })
        .collect()
}

/// Swept parameters go to the pipelines whose plugins declare them: tinySLAM has both,
/// the odometry baseline has no matcher to tune (`none`: no `sigma_xy`) and maps with
/// `prediction_only` (no `raw_quality`), so it runs once, Cartographer's matcher has no
/// `sigma_xy`, and a Cartographer odometry baseline has neither, so it runs once too.
#[test]
fn swept_parameters_apply_only_to_the_pipelines_that_have_them() {
    let tmp = tempfile::tempdir().unwrap();
    let p = repo().join("pipelines");
    std::fs::write(
        tmp.path().join("carto-odometry.toml"),
        format!(
            "extends = \"{}\"\n[fusion]\nplugin = \"prediction_only\"\n",
            p.join("cartographer.toml").display()
        ),
    )
    .unwrap();
    let sweep = tmp.path().join("applies.toml");
    let text = format!(
        "seeds = [1]\n\
         [[pipeline]]\nfile = \"{}\"\nlabel = \"tinySLAM\"\n\
         [[pipeline]]\nfile = \"{}\"\nlabel = \"odometry\"\n\
         [[pipeline]]\nfile = \"{}\"\nlabel = \"cartographer\"\n\
         [[pipeline]]\nfile = \"carto-odometry.toml\"\nlabel = \"carto-odometry\"\n\
         [[dataset]]\ninput = \"sim:office\"\nmax_scans = 20\n\
         [params]\n\"scan_matcher.sigma_xy\" = [0.05, 0.1]\n\"fusion.raw_quality\" = [0.6, 1.0]\n",
        p.join("tinyslam.toml").display(),
        p.join("odometry.toml").display(),
        p.join("cartographer.toml").display(),
    );
    std::fs::write(&sweep, &text).unwrap();
    let out = run_ok(slam().arg("sweep").arg(&sweep).arg("--list"));
    let rows = listed(&out);
    let of = |label: &str| -> Vec<&(String, String, String)> {
        rows.iter().filter(|r| r.0 == label).collect()
    };
    assert_eq!(
        (
            of("tinySLAM").len(),
            of("odometry").len(),
            of("cartographer").len(),
            of("carto-odometry").len()
        ),
        (4, 1, 2, 1),
        "{out}"
    );
    assert!(out.contains(": 8 runs"), "{out}");
    assert_eq!(of("odometry")[0].2, "", "{out}");
    assert!(
        of("cartographer").iter().all(|r| !r.2.contains("sigma_xy")),
        "{out}"
    );
    assert_eq!(of("carto-odometry")[0].2, "", "{out}");
    // The runs every parameter applies to keep the ids of the full grid.
    let full: Vec<String> = slam_sweep::plan(&slam_sweep::read_sweep(&sweep).unwrap())
        .into_iter()
        .filter(|r| r.pipeline == "tinySLAM")
        .map(|r| r.id)
        .collect();
    let ids: Vec<String> = of("tinySLAM").iter().map(|r| r.1.clone()).collect();
    assert_eq!(ids, full);
    // --plan-only stores the same plan.
    let dir = tmp.path().join("out");
    run_ok(
        slam()
            .arg("sweep")
            .arg(&sweep)
            .arg("--out")
            .arg(&dir)
            .arg("--plan-only"),
    );
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("sweep.json")).unwrap()).unwrap();
    let stored: Vec<&str> = plan["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["id"].as_str().unwrap())
        .collect();
    assert_eq!(
        stored,
        rows.iter().map(|r| r.1.as_str()).collect::<Vec<_>>()
    );
    // A parameter none of the pipelines has is an error at its line.
    std::fs::write(
        &sweep,
        text.replace("fusion.raw_quality", "fusion.raw_qualty"),
    )
    .unwrap();
    let (ok, err) = run(slam().arg("sweep").arg(&sweep).arg("--list"));
    assert!(!ok, "{err}");
    assert!(
        err.contains(&format!("{}:19:1:", sweep.display())) && err.contains("`fusion.raw_qualty`"),
        "{err}"
    );
}

#[test]
fn the_example_ablation_sweep_lists_its_runs() {
    let (ok, text) = run(slam()
        .arg("sweep")
        .arg(repo().join("pipelines/sweeps/tinyslam-sigma-xy.toml"))
        .arg("--list"));
    assert!(ok, "{text}");
    // 1 pipeline × 2 datasets × 4 values × 3 seeds.
    assert!(text.contains(": 24 runs"), "{text}");
    assert_eq!(
        text.matches("scan_matcher.sigma_xy=0.2").count(),
        6,
        "{text}"
    );
}

/// The comparison sweep of Filatov et al.'s layout names the benchmark logs by `data:` paths
/// and every reference pipeline; `--list` validates all of them without running.
#[test]
fn the_example_comparison_sweep_lists_its_runs() {
    slam_core::datasets::require_dataset("relations/aces.relations");
    let (ok, text) = run(slam()
        .arg("sweep")
        .arg(repo().join("pipelines/sweeps/filatov-benchmark.toml"))
        .arg("--list"));
    assert!(ok, "{text}");
    // tinySLAM, GMapping, Cartographer (online and offline) × 3 logs × 5 seeds.
    assert!(text.contains(": 45 runs"), "{text}");
    assert_eq!(text.matches("online,offline").count(), 15, "{text}");
}

/// The fault sweeps name every fault file of pipelines/faults/ once, each against the clean
/// office; `--list` parses every fault file and builds every pipeline without running.
#[test]
fn the_fault_sweeps_list_a_run_per_fault_and_seed() {
    let faults: Vec<String> = std::fs::read_dir(repo().join("pipelines/faults"))
        .unwrap()
        .map(|e| {
            e.unwrap()
                .path()
                .file_stem()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    assert_eq!(faults.len(), 9, "{faults:?}");
    for (file, runs, seeds) in [("faults.toml", 117, 3), ("faults-ci.toml", 33, 1)] {
        let (ok, text) = run(slam()
            .arg("sweep")
            .arg(repo().join("pipelines/sweeps").join(file))
            .arg("--list"));
        assert!(ok, "{text}");
        assert!(text.contains(&format!(": {runs} runs")), "{text}");
        for f in &faults {
            // 3 pipelines × the seeds.
            let rows = text.matches(&format!("\toffice+{f}\t")).count();
            assert_eq!(rows, 3 * seeds, "{file}: {f}\n{text}");
        }
    }
}

/// The small fault sweep runs in CI: every fault at its documented strength on the first 55 s
/// of the simulated office (and the fast-turn world), each default pipeline against its clean
/// run. Every row must meet the fault target (within 1.5× of clean or +0.02 m; docs/faults.md).
#[test]
fn the_ci_fault_sweep_meets_the_fault_target_for_every_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("faults-ci");
    run_ok(
        slam()
            .arg("sweep")
            .arg(repo().join("pipelines/sweeps/faults-ci.toml"))
            .arg("--out")
            .arg(&out)
            .args(["--jobs", "2"]),
    );
    run_ok(slam().arg("report").arg(&out));
    let csv = std::fs::read_to_string(out.join("fault_ratios.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    // 3 pipelines × (9 faults + the fast-turn world).
    assert_eq!(rows.len(), 30, "{csv}");
    let failed: Vec<String> = rows
        .iter()
        .filter(|r| r[col("pass")] != "true")
        .map(|r| {
            format!(
                "{} on {}: {} m against {} m",
                r[col("pipeline")],
                r[col("dataset")],
                r[col("faulty_mean")],
                r[col("baseline_mean")]
            )
        })
        .collect();
    assert!(failed.is_empty(), "{}\n{csv}", failed.join("\n"));
}

/// A lock file of a sweep's directory, opened as `slam sweep` opens it (flock needs no mode).
fn lock_file(out: &Path, name: &str) -> std::fs::File {
    std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(out.join(name))
        .unwrap()
}

/// Two sweeps on one output directory would run every run twice at once: the second is
/// refused, in one line that says who holds the directory, and nothing of it runs.
#[test]
fn a_second_sweep_on_the_same_directory_is_refused_and_names_the_first() {
    let tmp = tempfile::tempdir().unwrap();
    let sweep = small_sweep(tmp.path());
    let out = tmp.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    // The lock a running sweep holds (flock on sweep.lock), with its holder's line.
    let held = lock_file(&out, "sweep.lock");
    held.try_lock().unwrap();
    std::fs::write(
        out.join("sweep.lock"),
        "pid 4242 on testhost since 2026-12-24T10:00:00Z: slam sweep small.toml",
    )
    .unwrap();
    let (ok, err) = run(slam()
        .arg("sweep")
        .arg(&sweep)
        .arg("--out")
        .arg(&out)
        .arg("-q"));
    assert!(!ok);
    assert!(
        err.trim().lines().count() == 1
            && err.contains("is in use by pid 4242 on testhost")
            && err.contains("give another --out"),
        "{err}"
    );
    assert!(!out.join("runs").exists() && !out.join("sweep.json").exists());
    // A shard of it is refused too; once the lock is released the sweep runs.
    let (ok, _) = run(slam()
        .arg("sweep")
        .arg(&sweep)
        .args(["--shard", "1/2", "--plan-only", "--out"])
        .arg(&out));
    assert!(!ok);
    drop(held);
    run_ok(
        slam()
            .arg("sweep")
            .arg(&sweep)
            .args(["--plan-only", "--out"])
            .arg(&out),
    );
    assert!(out.join("sweep.json").exists());
}

/// The shards of one sweep share its directory, each shard once: a running shard (its lock
/// held by this process, as `slam sweep --shard` holds it) refuses the same shard and a whole
/// sweep, and lets the other shard run.
#[test]
fn the_shards_of_one_sweep_share_a_directory_each_shard_once() {
    let tmp = tempfile::tempdir().unwrap();
    let sweep = small_sweep(tmp.path());
    let out = tmp.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let dir_lock = lock_file(&out, "sweep.lock");
    dir_lock.try_lock_shared().unwrap();
    let shard_lock = lock_file(&out, "shard-2-of-2.lock");
    shard_lock.try_lock().unwrap();
    std::fs::write(
        out.join("shard-2-of-2.lock"),
        "pid 4243 on testhost since 2026-12-24T10:00:00Z: slam sweep small.toml --shard 2/2",
    )
    .unwrap();
    let shard = |k: &str| {
        let mut cmd = slam();
        cmd.arg("sweep")
            .arg(&sweep)
            .args(["--shard", k, "--plan-only", "--out"])
            .arg(&out);
        run(&mut cmd)
    };
    let (ok, err) = shard("2/2");
    assert!(
        !ok && err.trim().lines().count() == 1 && err.contains("is in use by pid 4243"),
        "{err}"
    );
    let (ok, err) = run(slam()
        .arg("sweep")
        .arg(&sweep)
        .arg("--out")
        .arg(&out)
        .arg("-q"));
    assert!(!ok && err.contains("shards of a sweep"), "{err}");
    assert!(!out.join("runs").exists());
    let (ok, err) = shard("1/2");
    assert!(ok, "{err}");
    drop((dir_lock, shard_lock));
    run_ok(
        slam()
            .arg("sweep")
            .arg(&sweep)
            .args(["--plan-only", "--out"])
            .arg(&out),
    );
}
