//! `slam sweep` and `slam report`: runs a sweep's runs, each as a child process of this
//! executable (`slam run ... --out DIR/runs/<id>`), so a run that fails, panics or aborts
//! its process is recorded as failed and the sweep goes on; then evaluates the stored
//! trajectories and writes the report.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use clap::Args;
use slam_core::{Pose2, StampedPose};
use slam_eval::read_relations;
use slam_sweep::record::{self, Started};
use slam_sweep::{PlanFile, RunRecord, RunSpec, Shard, Status, Trajectory, TrajectoryResult};

use crate::report::Evaluation;

#[derive(Args, Clone, Debug)]
pub struct SweepArgs {
    /// Sweep file (TOML).
    pub sweep: PathBuf,
    /// Output directory; finished runs in it are skipped, so rerunning resumes.
    #[arg(long, short, required_unless_present_any = ["list"])]
    pub out: Option<PathBuf>,
    /// Runs at a time (default: the number of CPUs).
    #[arg(long, short)]
    pub jobs: Option<usize>,
    /// Run only shard K of N (1 ≤ K ≤ N): a deterministic 1/N of the runs.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<Shard>,
    /// Print the planned runs and validate the sweep file and every pipeline; run nothing.
    #[arg(long)]
    pub list: bool,
    /// Write the plan into --out and run nothing: `slam report` then counts every planned run,
    /// e.g. when the runs were done by several partial sweep files or machines.
    #[arg(long, requires = "out")]
    pub plan_only: bool,
    /// Also rerun runs that are stored as failed (by default they are finished too).
    #[arg(long)]
    pub retry_failed: bool,
    /// Extra directory to search for plugin libraries (repeatable), passed to every run.
    #[arg(long = "plugin-dir", value_name = "DIR")]
    pub plugin_dirs: Vec<PathBuf>,
    /// Stop a run that takes longer than this many seconds (a hung plugin) and record it as
    /// failed, with the plugin call it was in. Default: no limit.
    #[arg(long, value_name = "SECONDS", value_parser = clap::value_parser!(u64).range(1..))]
    pub run_timeout: Option<u64>,
    /// No line per finished run.
    #[arg(long, short)]
    pub quiet: bool,
    #[command(flatten)]
    pub slurm: crate::slurm::SlurmArgs,
}

pub fn plan_file(sweep: &slam_sweep::Sweep, runs: &[RunSpec]) -> PlanFile {
    PlanFile {
        name: sweep.name.clone(),
        description: sweep.description.clone(),
        sweep_file: sweep.file.display().to_string(),
        params: sweep.params.iter().map(|p| p.key.clone()).collect(),
        runs: runs.to_vec(),
    }
}

/// The `stage.key` names each pipeline of the sweep has, resolved as `slam check` resolves
/// it (with the pipeline's own `set`, the plugin libraries loaded): every key its plugins
/// declare, the host's keys of each stage, and `plugin`/`library`. `None` for a pipeline
/// that does not resolve: every swept parameter is planned for it, and its runs fail with
/// the pipeline's own error.
fn declared_keys(
    sweep: &slam_sweep::Sweep,
    plugin_dirs: &[PathBuf],
) -> BTreeMap<String, Option<BTreeSet<String>>> {
    sweep
        .pipelines
        .iter()
        .map(|p| {
            let args = crate::PipelineArgs {
                pipeline: p.file.clone(),
                overrides: p.set.clone(),
                plugin_dirs: plugin_dirs.to_vec(),
            };
            let keys = crate::assemble::resolve_pipeline(&args, false)
                .ok()
                .map(|(resolved, _)| {
                    let mut keys = BTreeSet::new();
                    for s in &resolved.stages {
                        let table = s.kind.table();
                        let names = ["plugin", "library"]
                            .into_iter()
                            .chain(s.info.params.iter().map(|x| x.name.as_str()))
                            .chain(s.host.0.keys().map(String::as_str));
                        keys.extend(names.map(|k| format!("{table}.{k}")));
                    }
                    keys
                });
            (p.label.clone(), keys)
        })
        .collect()
}

/// Plans the sweep, each swept parameter for the pipelines that have it, and keeps the runs
/// of `shard`.
pub fn planned(
    a_sweep: &Path,
    shard: Option<Shard>,
    plugin_dirs: &[PathBuf],
) -> Result<(slam_sweep::Sweep, Vec<RunSpec>, Vec<RunSpec>), String> {
    let sweep = slam_sweep::read_sweep(a_sweep)?;
    let keys = declared_keys(&sweep, plugin_dirs);
    let applies = |p: &slam_sweep::PipelineAxis, key: &str| {
        keys.get(&p.label)
            .and_then(Option::as_ref)
            .is_none_or(|k| k.contains(key))
    };
    slam_sweep::check_applicable(&sweep, applies)?;
    let all = slam_sweep::plan_with(&sweep, applies);
    let mine = all
        .iter()
        .enumerate()
        .filter(|(i, _)| shard.is_none_or(|s| s.contains(*i)))
        .map(|(_, r)| r.clone())
        .collect();
    Ok((sweep, all, mine))
}

pub fn sweep(a: &SweepArgs, verbose: bool) -> Result<(), String> {
    let (sweep, all, mine) = planned(&a.sweep, a.shard, &a.plugin_dirs)?;
    if a.list {
        return list(a, &sweep, &all, &mine, verbose);
    }
    let out = a.out.clone().expect("clap requires --out without --list");
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    let lock = crate::lock::lock_sweep_dir(&out, a.shard)?;
    record::write_plan(&out, &plan_file(&sweep, &all))?;
    if a.plan_only {
        eprintln!(
            "{}: plan of {} runs written to {}",
            a.sweep.display(),
            all.len(),
            out.join("sweep.json").display()
        );
        return Ok(());
    }
    let finished = |r: &RunSpec| match record::read_record(&out, &r.id) {
        Some(rec) => rec.status == Status::Ok || !a.retry_failed,
        None => false,
    };
    let todo: Vec<&RunSpec> = mine.iter().filter(|r| !finished(r)).collect();
    if a.slurm.wanted() {
        if a.shard.is_some() {
            return Err("--slurm and --emit-slurm make the shards themselves; drop --shard".into());
        }
        // The array's tasks are the shards, which take the directory's lock themselves.
        drop(lock);
        return crate::slurm::submit(
            &a.slurm,
            &sweep.name,
            &a.sweep,
            &out,
            &a.plugin_dirs,
            a.run_timeout,
            &all,
            todo.len(),
        );
    }
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = a.jobs.unwrap_or(cpus).max(1);
    // Each run's own rayon pool gets an equal share of the CPUs.
    let threads = (cpus / jobs).max(1);
    eprintln!(
        "{}: {} runs planned{}, {} already finished, {} to run, {jobs} at a time; results in {}",
        sweep.name,
        all.len(),
        a.shard
            .map(|s| format!(", {} in shard {}/{}", mine.len(), s.index, s.count))
            .unwrap_or_default(),
        mine.len() - todo.len(),
        todo.len(),
        out.display()
    );
    let exe =
        std::env::current_exe().map_err(|e| format!("cannot find the slam executable: {e}"))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| e.to_string())?;
    let done = AtomicUsize::new(0);
    let failed = AtomicUsize::new(0);
    let total = todo.len();
    let result: Result<(), String> = pool.install(|| {
        use rayon::prelude::*;
        todo.par_iter().try_for_each(|run| {
            let rec = execute(run, &out, &exe, threads, a, sweep.rpe_delta);
            record::write_record(&out, &rec)?;
            let n = done.fetch_add(1, Ordering::SeqCst) + 1;
            if rec.status == Status::Failed {
                failed.fetch_add(1, Ordering::SeqCst);
            }
            if !a.quiet {
                let what = match &rec.error {
                    Some(e) => format!("FAILED: {e}"),
                    None => "ok".to_owned(),
                };
                eprintln!(
                    "[{n}/{total}] {} ({:.1} s) {what}",
                    run.id, rec.wall_seconds
                );
            }
            Ok(())
        })
    });
    result?;
    let stored = record::load(&out)?;
    let merged = slam_sweep::merge(&[stored]);
    slam_sweep::write_report(&merged, &out)?;
    let f = failed.load(Ordering::SeqCst);
    eprintln!(
        "{}{}; report in {}",
        merged.counts(),
        if f > 0 {
            format!(" ({f} failed in this invocation)")
        } else {
            String::new()
        },
        out.join("report.md").display()
    );
    Ok(())
}

/// `--list`: the planned runs, each pipeline and override combination validated.
fn list(
    a: &SweepArgs,
    sweep: &slam_sweep::Sweep,
    all: &[RunSpec],
    runs: &[RunSpec],
    verbose: bool,
) -> Result<(), String> {
    let mut problems: Vec<String> = Vec::new();
    let mut checked: Vec<(String, Vec<String>)> = Vec::new();
    for r in runs {
        let key = (r.pipeline_file.clone(), r.overrides.clone());
        if checked.contains(&key) {
            continue;
        }
        checked.push(key);
        let args = crate::PipelineArgs {
            pipeline: PathBuf::from(&r.pipeline_file),
            overrides: r.overrides.clone(),
            plugin_dirs: a.plugin_dirs.clone(),
        };
        let check = crate::assemble::resolve_pipeline(&args, verbose)
            .and_then(|(p, reg)| crate::assemble::build_stages(&p, &reg, 0).map(|_| ()));
        if let Err(e) = check {
            let mut msg = format!("pipeline `{}`", r.pipeline);
            if !r.overrides.is_empty() {
                msg += &format!(" with {}", r.overrides.join(" "));
            }
            problems.push(format!("{msg}: {e}"));
        }
    }
    let status = |r: &RunSpec| -> &'static str {
        match a.out.as_ref().and_then(|o| record::read_record(o, &r.id)) {
            Some(rec) if rec.status == Status::Ok => "done",
            Some(_) => "failed",
            None => "todo",
        }
    };
    println!("run_id\tstatus\tpipeline\tdataset\tseed\ttrajectories\toverrides");
    for r in runs {
        println!(
            "{}\t{}\t{}\t{}\t{}\t{}\t{}",
            r.id,
            status(r),
            r.pipeline,
            r.dataset,
            r.seed,
            r.trajectories.join(","),
            r.overrides.join(" ")
        );
    }
    eprintln!(
        "{}: {} runs ({} pipelines × {} datasets × {} parameter combinations × {} seeds{})",
        a.sweep.display(),
        runs.len(),
        sweep.pipelines.len(),
        sweep.datasets.len(),
        {
            // Per pipeline: the combinations of the parameters that apply to it.
            let n: Vec<usize> = sweep
                .pipelines
                .iter()
                .map(|p| {
                    let mut combos: Vec<&Vec<(String, String)>> = all
                        .iter()
                        .filter(|r| r.pipeline == p.label)
                        .map(|r| &r.params)
                        .collect();
                    combos.sort();
                    combos.dedup();
                    combos.len().max(1)
                })
                .collect();
            distinct(n)
        },
        distinct(sweep.pipelines.iter().map(|p| p.seeds.len()).collect()),
        a.shard
            .map(|s| format!("; shard {}/{}", s.index, s.count))
            .unwrap_or_default()
    );
    if problems.is_empty() {
        eprintln!("{}: ok", a.sweep.display());
        Ok(())
    } else {
        for p in &problems[1..] {
            eprintln!("error: {p}");
        }
        Err(problems[0].clone())
    }
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Runs one run in a child process and evaluates what it stored. Never fails: whatever
/// goes wrong is the run's error.
fn execute(
    run: &RunSpec,
    out: &Path,
    exe: &Path,
    threads: usize,
    a: &SweepArgs,
    rpe_delta: f64,
) -> RunRecord {
    let started = Instant::now();
    let mut rec = RunRecord {
        run: run.clone(),
        status: Status::Failed,
        error: None,
        results: Vec::new(),
        wall_seconds: 0.0,
        run_seconds: None,
        seconds_per_scan: None,
        peak_memory_mib: None,
        scans: None,
        pipeline_warnings: Vec::new(),
        host: crate::report::host_name(),
        started_at: unix_now(),
        finished_at: 0.0,
    };
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run_child(run, out, exe, threads, a, rpe_delta, &mut rec)
    }));
    rec.wall_seconds = started.elapsed().as_secs_f64();
    rec.finished_at = unix_now();
    match outcome {
        Ok(Ok(())) => rec.status = Status::Ok,
        Ok(Err(e)) => rec.error = Some(e),
        Err(p) => {
            rec.error = Some(format!(
                "panicked: {}",
                slam_core::error::panic_message(&*p)
            ))
        }
    }
    rec
}

fn run_child(
    run: &RunSpec,
    out: &Path,
    exe: &Path,
    threads: usize,
    a: &SweepArgs,
    rpe_delta: f64,
    rec: &mut RunRecord,
) -> Result<(), String> {
    let plugin_dirs = &a.plugin_dirs;
    let dir = record::run_dir(out, &run.id);
    // A directory without result.json is left from an interrupted attempt: start afresh.
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    record::write_started(
        out,
        &run.id,
        &Started {
            host: rec.host.clone(),
            pid: std::process::id(),
        },
    )?;
    let log_path = dir.join("log.txt");
    let log =
        std::fs::File::create(&log_path).map_err(|e| format!("{}: {e}", log_path.display()))?;
    let mut cmd = Command::new(exe);
    cmd.arg("run")
        .arg(&run.pipeline_file)
        .arg("--input")
        .arg(&run.input)
        .arg("--out")
        .arg(&dir)
        .arg("--seed")
        .arg(run.seed.to_string())
        .arg("--quiet");
    if let Some(n) = run.max_scans {
        cmd.arg("--max-scans").arg(n.to_string());
    }
    let on_off = |v: bool| if v { "on" } else { "off" };
    if let Some(v) = run.odometry_direction_from_twist {
        cmd.arg(format!("--odometry-direction-from-twist={}", on_off(v)));
    }
    if let Some(v) = run.acquisition_order {
        cmd.arg(format!("--acquisition-order={}", on_off(v)));
    }
    if let Some(v) = run.carmen_beam_angles {
        cmd.arg(format!(
            "--beam-angles={}",
            if v { "carmen" } else { "declared" }
        ));
    }
    if let Some(d) = run.scan_delay {
        cmd.arg(format!("--scan-delay={d}"));
    }
    if let Some(f) = &run.faults {
        cmd.arg("--faults").arg(f);
    }
    for s in &run.overrides {
        cmd.arg("--set").arg(s);
    }
    if let Some(r) = &run.relations {
        cmd.arg("--relations").arg(r);
    }
    if let Some(g) = &run.ground_truth {
        cmd.arg("--ground-truth").arg(g);
    }
    for d in plugin_dirs {
        cmd.arg("--plugin-dir").arg(d);
    }
    cmd.env("RAYON_NUM_THREADS", threads.to_string())
        .stdin(Stdio::null())
        .stdout(log.try_clone().map_err(|e| e.to_string())?)
        .stderr(log);
    kill_with_parent(&mut cmd);
    let mut child = cmd
        .spawn()
        .map_err(|e| format!("cannot start {}: {e}", exe.display()))?;
    let limit = a.run_timeout.map(std::time::Duration::from_secs);
    let ended =
        crate::child::wait(&mut child, limit).map_err(|e| format!("waiting for the run: {e}"))?;
    if ended.timed_out {
        return Err(format!(
            "stopped after {} s (--run-timeout): {}",
            a.run_timeout.unwrap_or_default(),
            child_error(&log_path, ended.status)
        ));
    }
    if !ended.status.success() {
        return Err(child_error(&log_path, ended.status));
    }
    let json_path = dir.join("run.json");
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&json_path)
            .map_err(|e| format!("{}: {e}", json_path.display()))?,
    )
    .map_err(|e| format!("{}: {e}", json_path.display()))?;
    rec.run_seconds = json["run_seconds"].as_f64();
    rec.seconds_per_scan = json["seconds_per_processed_scan"].as_f64();
    rec.peak_memory_mib = json["peak_memory_mib"].as_f64();
    rec.scans = json["scans"].as_u64().map(|n| n as usize);
    rec.pipeline_warnings = json["pipeline_warnings"]
        .as_array()
        .map(|w| {
            w.iter()
                .filter_map(|x| x.as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default();
    // The run's own record of its input's laser mounting (every `slam run` writes it).
    let laser_offset = crate::commands::laser_offset_in(&json, &json_path)?;
    let gt_path = match &run.ground_truth {
        // The run wrote the log's recorded poses beside its trajectory.
        Some(g) if g == slam_sweep::spec::RECORDED_POSES => Some(dir.join("ground_truth.tum")),
        Some(g) => Some(PathBuf::from(g)),
        None => Some(dir.join("ground_truth.tum")).filter(|p| p.exists()),
    };
    let gt = gt_path
        .map(|p| slam_io::read_tum(&p).map_err(|e| e.to_string()))
        .transpose()?;
    for t in run.trajectories() {
        rec.results.push(evaluate(
            &dir,
            t,
            run,
            gt.as_deref(),
            laser_offset,
            rpe_delta,
        ));
    }
    Ok(())
}

/// Children die with the thread that started them, so a killed sweep leaves no run
/// behind that would race with the rerun writing the same directory.
fn kill_with_parent(cmd: &mut Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cmd;
}

/// The one-line error of a failed child: its `error: ...` line, or how it ended.
fn child_error(log: &Path, status: std::process::ExitStatus) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    if let Some(line) = crate::child::last_error(&text) {
        return line.to_owned();
    }
    let last = text.lines().rev().find(|l| !l.trim().is_empty());
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        if status.signal().is_some() {
            return format!(
                "{}{}",
                crate::child::describe(status),
                last.map(|l| format!(" (last output: {})", l.trim()))
                    .unwrap_or_default()
            );
        }
    }
    format!(
        "exited with {status}{}",
        last.map(|l| format!(": {}", l.trim())).unwrap_or_default()
    )
}

fn path_length(p: &[StampedPose]) -> f64 {
    p.windows(2)
        .map(|w| (w[1].pose.x - w[0].pose.x).hypot(w[1].pose.y - w[0].pose.y))
        .sum()
}

/// Evaluates one stored trajectory as `slam eval` does, and writes its error along the
/// trajectory (`errors_<trajectory>.tsv`) for the plots.
fn evaluate(
    dir: &Path,
    t: Trajectory,
    run: &RunSpec,
    gt: Option<&[StampedPose]>,
    laser_offset: Option<Pose2>,
    rpe_delta: f64,
) -> TrajectoryResult {
    let mut res = TrajectoryResult {
        trajectory: t.name().to_owned(),
        metrics: Default::default(),
        error: None,
    };
    if let Err(e) = evaluate_into(dir, t, run, gt, laser_offset, rpe_delta, &mut res) {
        res.error = Some(e);
    }
    res
}

fn evaluate_into(
    dir: &Path,
    t: Trajectory,
    run: &RunSpec,
    gt: Option<&[StampedPose]>,
    laser_offset: Option<Pose2>,
    rpe_delta: f64,
    res: &mut TrajectoryResult,
) -> Result<(), String> {
    let traj = slam_io::read_tum(&dir.join(t.file())).map_err(|e| e.to_string())?;
    let m = &mut res.metrics;
    m.insert("length".into(), path_length(&traj));
    let mut ev = Evaluation::default();
    let mut errors = String::from("# time distance error (m)\n");
    if let Some(r) = &run.relations {
        let offset = laser_offset
            .ok_or_else(|| format!("{}: no input.laser_offset", dir.join("run.json").display()))?;
        let rels = read_relations(r).map_err(|e| e.to_string())?;
        for e in ev.add_read_relations(&traj, &rels, Path::new(r), true, true, offset) {
            if e.matched {
                errors += &format!("{} nan {}\n", e.t1, e.translational);
            }
        }
    }
    if let Some(gt) = gt {
        m.insert("gt_length".into(), path_length(gt));
        // As `slam run`: a short run keeps its ATE when RPE has no pairs.
        if let Err(e) = ev.add_ground_truth(gt, &traj, rpe_delta)
            && ev.ate.is_none()
        {
            return Err(e);
        }
        if let Some(ate) = &ev.ate {
            // Per-pose ATE error after the same alignment, against distance along the
            // ground truth.
            let pairs = slam_eval::associate(gt, &traj, &ate.options.association);
            let mut along = vec![0.0; gt.len()];
            for i in 1..gt.len() {
                along[i] = along[i - 1]
                    + (gt[i].pose.x - gt[i - 1].pose.x).hypot(gt[i].pose.y - gt[i - 1].pose.y);
            }
            for (gi, ei) in pairs {
                let p = ate.transform.apply(&traj[ei].pose);
                let err = (p.x - gt[gi].pose.x).hypot(p.y - gt[gi].pose.y);
                errors += &format!("{} {} {}\n", gt[gi].stamp, along[gi], err);
            }
        }
    }
    if let Some(r) = &ev.relations_freiburg {
        m.insert("rel_freiburg_trans".into(), r.translation_abs.mean);
        m.insert("rel_freiburg_rot".into(), r.rotation_abs.mean);
    }
    if let Some(r) = &ev.relations_cartographer {
        m.insert("rel_cartographer_trans".into(), r.translation_abs.mean);
        m.insert("rel_cartographer_rot".into(), r.rotation_abs.mean);
    }
    if let Some(a) = &ev.ate {
        m.insert("ate_rmse".into(), a.translation.rmse);
        m.insert("ate_rot_rmse".into(), a.rotation.rmse);
    }
    if let Some(r) = &ev.rpe {
        m.insert("rpe_rmse".into(), r.translation.rmse);
        m.insert("rpe_rot_rmse".into(), r.rotation.rmse);
    }
    m.retain(|_, v| v.is_finite());
    let p = dir.join(format!("errors_{}.tsv", t.name()));
    slam_io::atomic_write(&p, errors.as_bytes()).map_err(|e| format!("{}: {e}", p.display()))?;
    Ok(())
}

#[derive(Args, Clone, Debug)]
pub struct ReportArgs {
    /// Sweep output directories (e.g. one per shard or machine); results are merged.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Where to write results.csv, report.md and plots/ (default: the first directory).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
}

pub fn report(a: &ReportArgs) -> Result<(), String> {
    let stored = a
        .dirs
        .iter()
        .map(|d| record::load(d))
        .collect::<Result<Vec<_>, _>>()?;
    let merged = slam_sweep::merge(&stored);
    let out = a.out.clone().unwrap_or_else(|| a.dirs[0].clone());
    slam_sweep::write_report(&merged, &out)?;
    eprintln!(
        "{}; report in {}",
        merged.counts(),
        out.join("report.md").display()
    );
    Ok(())
}

/// The distinct counts of a listing's summary, "2 or 4".
fn distinct(mut n: Vec<usize>) -> String {
    n.sort_unstable();
    n.dedup();
    n.iter()
        .map(|k| k.to_string())
        .collect::<Vec<_>>()
        .join(" or ")
}
