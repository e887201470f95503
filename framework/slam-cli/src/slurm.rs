//! `slam sweep --slurm` / `--emit-slurm`: the sweep as one Slurm job array, one task per
//! shard, every task running `slam sweep SWEEP --out DIR --shard $SLURM_ARRAY_TASK_ID/N` on
//! the shared output directory. Finished runs are skipped, so resubmitting finishes a
//! partly failed or pre-empted array.

use std::path::{Path, PathBuf};
use std::process::Command;

use clap::Args;
use slam_sweep::record;
use slam_sweep::{RunSpec, Status};

#[derive(Args, Clone, Debug, Default)]
pub struct SlurmArgs {
    /// Submit the sweep as a Slurm job array with sbatch (one task per shard).
    #[arg(long)]
    pub slurm: bool,
    /// Write the batch script to FILE instead of submitting it.
    #[arg(long, value_name = "FILE", conflicts_with = "slurm")]
    pub emit_slurm: Option<PathBuf>,
    /// Array tasks (shards). Default: one per 4 runs to do, at most 100.
    #[arg(long)]
    pub shards: Option<usize>,
    /// Slurm partition.
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit per task, HH:MM:SS (default: suggested from finished runs).
    #[arg(long, value_name = "HH:MM:SS")]
    pub time: Option<String>,
    /// CPUs per task; each task runs this many runs at a time.
    #[arg(long, default_value_t = 1)]
    pub cpus_per_task: usize,
    /// Memory per task, as sbatch takes it (e.g. 2G; default: suggested from finished runs).
    #[arg(long)]
    pub mem: Option<String>,
    /// Extra sbatch option, e.g. `--sbatch-arg=--account=slam` (repeatable).
    #[arg(long = "sbatch-arg", value_name = "ARG", allow_hyphen_values = true)]
    pub sbatch_args: Vec<String>,
}

impl SlurmArgs {
    pub fn wanted(&self) -> bool {
        self.slurm || self.emit_slurm.is_some()
    }
}

/// Resource suggestion for one array task from the finished runs' `run.json` figures.
pub struct Suggestion {
    pub time: String,
    pub mem_mib: Option<u64>,
    pub note: String,
}

fn hms(seconds: f64) -> String {
    let s = seconds.ceil().max(60.0) as u64;
    format!("{:02}:{:02}:{:02}", s / 3600, (s / 60) % 60, s % 60)
}

fn valid_hms(s: &str) -> bool {
    let parts: Vec<&str> = s.split(':').collect();
    parts.len() == 3
        && parts
            .iter()
            .all(|p| !p.is_empty() && p.chars().all(|c| c.is_ascii_digit()))
}

/// A task runs `per_task` runs, `cpus` at a time. Time: the slowest finished run per wave
/// of runs, doubled, plus 5 minutes for start-up and the report. Memory: the largest peak
/// per concurrent run, 1.5×, plus 256 MiB for the sweep process.
pub fn suggest(finished: &[slam_sweep::RunRecord], per_task: usize, cpus: usize) -> Suggestion {
    let ok: Vec<&slam_sweep::RunRecord> =
        finished.iter().filter(|r| r.status == Status::Ok).collect();
    if ok.is_empty() {
        return Suggestion {
            time: "01:00:00".into(),
            mem_mib: None,
            note: "no finished runs to estimate from: time limit 1 h, the cluster's default \
                   memory (run a shard locally first, e.g. --shard 1/50, for a suggestion)"
                .into(),
        };
    }
    let wall = ok.iter().map(|r| r.wall_seconds).fold(0.0, f64::max);
    let waves = per_task.div_ceil(cpus.max(1)).max(1);
    let time = hms(wall * waves as f64 * 2.0 + 300.0);
    let peak = ok
        .iter()
        .filter_map(|r| r.peak_memory_mib)
        .fold(0.0, f64::max);
    let mem_mib = (peak > 0.0).then(|| (peak * 1.5 * cpus.max(1) as f64 + 256.0).ceil() as u64);
    Suggestion {
        time,
        mem_mib,
        note: format!(
            "from {} finished runs: slowest {wall:.1} s, largest peak memory {peak:.0} MiB; \
             {per_task} runs per task, {cpus} at a time",
            ok.len()
        ),
    }
}

fn quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-:=+,@%".contains(c))
    {
        s.to_owned()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

fn absolute(p: &Path) -> Result<PathBuf, String> {
    std::path::absolute(p).map_err(|e| format!("{}: {e}", p.display()))
}

fn data_root() -> Result<PathBuf, String> {
    let root = slam_core::datasets::dataset_root();
    std::fs::canonicalize(&root).or_else(|_| absolute(&root))
}

/// The batch script of the sweep's job array.
#[allow(clippy::too_many_arguments)]
pub fn batch_script(
    a: &SlurmArgs,
    name: &str,
    exe: &Path,
    sweep: &Path,
    out: &Path,
    plugin_dirs: &[PathBuf],
    run_timeout: Option<u64>,
    shards: usize,
    suggestion: &Suggestion,
) -> Result<String, String> {
    let (exe, sweep, out) = (absolute(exe)?, absolute(sweep)?, absolute(out)?);
    let mut s = String::from("#!/bin/bash\n");
    let job: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .take(40)
        .collect();
    s += &format!("#SBATCH --job-name=slam-{job}\n");
    s += &format!("#SBATCH --array=1-{shards}\n");
    s += &format!(
        "#SBATCH --output={}\n",
        out.join("slurm/%A_%a.out").display()
    );
    s += &format!("#SBATCH --cpus-per-task={}\n", a.cpus_per_task);
    s += &format!("# Suggested resources, {}.\n", suggestion.note);
    s += &format!(
        "#SBATCH --time={}\n",
        a.time.as_deref().unwrap_or(&suggestion.time)
    );
    match (&a.mem, suggestion.mem_mib) {
        (Some(m), _) => s += &format!("#SBATCH --mem={m}\n"),
        (None, Some(m)) => s += &format!("#SBATCH --mem={m}M\n"),
        (None, None) => {}
    }
    if let Some(p) = &a.partition {
        s += &format!("#SBATCH --partition={p}\n");
    }
    for arg in &a.sbatch_args {
        s += &format!("#SBATCH {arg}\n");
    }
    s += "# A pre-empted or failed task loses only its runs in flight: submit again to finish.\n";
    s += "set -euo pipefail\n";
    s += &format!(
        "export SLAM_DATA_DIR={}\n",
        quote(&data_root()?.to_string_lossy())
    );
    if let Ok(p) = std::env::var("SLAM_PLUGIN_PATH") {
        s += &format!("export SLAM_PLUGIN_PATH={}\n", quote(&p));
    }
    let mut cmd = vec![
        quote(&exe.to_string_lossy()),
        "sweep".into(),
        quote(&sweep.to_string_lossy()),
        "--out".into(),
        quote(&out.to_string_lossy()),
        format!("--shard \"$SLURM_ARRAY_TASK_ID/{shards}\""),
        format!("--jobs {}", a.cpus_per_task),
    ];
    for d in plugin_dirs {
        cmd.push(format!(
            "--plugin-dir {}",
            quote(&absolute(d)?.to_string_lossy())
        ));
    }
    if let Some(t) = run_timeout {
        cmd.push(format!("--run-timeout {t}"));
    }
    s += &format!("exec {}\n", cmd.join(" "));
    Ok(s)
}

/// Writes (and with `--slurm`, submits) the job array. `todo` are the runs not finished.
#[allow(clippy::too_many_arguments)]
pub fn submit(
    a: &SlurmArgs,
    name: &str,
    sweep: &Path,
    out: &Path,
    plugin_dirs: &[PathBuf],
    run_timeout: Option<u64>,
    all: &[RunSpec],
    todo: usize,
) -> Result<(), String> {
    if !valid_hms(a.time.as_deref().unwrap_or("0:0:0")) {
        return Err(format!(
            "--time {}: expected HH:MM:SS",
            a.time.as_deref().unwrap_or_default()
        ));
    }
    if a.cpus_per_task == 0 {
        return Err("--cpus-per-task must be at least 1".into());
    }
    let shards = a.shards.unwrap_or(todo.div_ceil(4).clamp(1, 100));
    if shards == 0 {
        return Err("--shards must be at least 1".into());
    }
    let per_task = all.len().div_ceil(shards);
    let stored = record::load(out)?;
    let suggestion = suggest(&stored.records, per_task, a.cpus_per_task);
    let exe =
        std::env::current_exe().map_err(|e| format!("cannot find the slam executable: {e}"))?;
    let script = batch_script(
        a,
        name,
        &exe,
        sweep,
        out,
        plugin_dirs,
        run_timeout,
        shards,
        &suggestion,
    )?;
    if let Some(f) = &a.emit_slurm {
        slam_io::atomic_write(f, script.as_bytes()).map_err(|e| format!("{}: {e}", f.display()))?;
        eprintln!(
            "wrote {} ({shards} array tasks for {todo} runs to do); submit it with: sbatch {}",
            f.display(),
            f.display()
        );
        return Ok(());
    }
    let dir = out.join("slurm");
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis());
    let path = dir.join(format!("sweep-{stamp}.sbatch"));
    slam_io::atomic_write(&path, script.as_bytes())
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let output = Command::new("sbatch")
        .arg("--parsable")
        .arg(&path)
        .output()
        .map_err(|e| format!("cannot run sbatch (is Slurm installed?): {e}"))?;
    if !output.status.success() {
        let err = String::from_utf8_lossy(&output.stderr);
        return Err(format!(
            "sbatch {}: {}",
            path.display(),
            err.trim().replace('\n', " ")
        ));
    }
    let text = String::from_utf8_lossy(&output.stdout);
    let job = text.trim().split(';').next().unwrap_or("").to_owned();
    println!("{job}");
    eprintln!(
        "submitted job array {job}: {shards} tasks for {todo} runs to do (script {})\n\
         follow it with:  squeue -j {job}   and   slam report {}\n\
         task logs in {}; submit the same command again to finish runs that did not",
        path.display(),
        out.display(),
        dir.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_limits_are_hh_mm_ss() {
        assert_eq!(hms(59.0), "00:01:00");
        assert_eq!(hms(3725.2), "01:02:06");
        assert!(valid_hms("00:30:00") && !valid_hms("30m") && !valid_hms("1:2"));
    }
}
