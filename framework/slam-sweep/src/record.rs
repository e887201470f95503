//! What a sweep stores: the plan (`sweep.json`), and per run `runs/<id>/result.json`,
//! written atomically once the run is finished (evaluated or failed). A run directory
//! without `result.json` is a run in flight or one that was interrupted.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::plan::RunSpec;

/// A metric of a trajectory, as stored in results.
pub struct MetricInfo {
    pub key: &'static str,
    pub title: &'static str,
    pub unit: &'static str,
}

/// Every metric a run can have, in column order. Which ones a run has depends on its
/// ground truth: relations files give the relations metric, trajectories give ATE/RPE.
pub const METRICS: &[MetricInfo] = &[
    MetricInfo {
        key: "ate_rmse",
        title: "ATE RMSE (translation)",
        unit: "m",
    },
    MetricInfo {
        key: "ate_rot_rmse",
        title: "ATE RMSE (rotation)",
        unit: "deg",
    },
    MetricInfo {
        key: "rpe_rmse",
        title: "RPE RMSE (translation)",
        unit: "m",
    },
    MetricInfo {
        key: "rpe_rot_rmse",
        title: "RPE RMSE (rotation)",
        unit: "deg",
    },
    MetricInfo {
        key: "rel_freiburg_trans",
        title: "Relations metric, Freiburg variant, mean |translation error|",
        unit: "m",
    },
    MetricInfo {
        key: "rel_freiburg_rot",
        title: "Relations metric, Freiburg variant, mean |rotation error|",
        unit: "deg",
    },
    MetricInfo {
        key: "rel_cartographer_trans",
        title: "Relations metric, Cartographer variant, mean |translation error|",
        unit: "m",
    },
    MetricInfo {
        key: "rel_cartographer_rot",
        title: "Relations metric, Cartographer variant, mean |rotation error|",
        unit: "deg",
    },
    MetricInfo {
        key: "length",
        title: "Trajectory length",
        unit: "m",
    },
    MetricInfo {
        key: "gt_length",
        title: "Ground-truth trajectory length",
        unit: "m",
    },
];

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Ok,
    Failed,
}

/// The evaluation of one trajectory of a run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrajectoryResult {
    pub trajectory: String,
    /// Metric key → value.
    pub metrics: BTreeMap<String, f64>,
    /// Why the evaluation failed, if it did (the run itself succeeded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// A finished run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunRecord {
    pub run: RunSpec,
    pub status: Status,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    pub results: Vec<TrajectoryResult>,
    /// The child process from start to exit, seconds.
    pub wall_seconds: f64,
    /// The engine's run over the log (`run.json`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_seconds: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seconds_per_scan: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_memory_mib: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scans: Option<usize>,
    /// What `slam check` warned about the run's pipeline (run.json's `pipeline_warnings`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pipeline_warnings: Vec<String>,
    #[serde(default)]
    pub host: String,
    /// When the run started and ended, seconds since the Unix epoch.
    #[serde(default)]
    pub started_at: f64,
    #[serde(default)]
    pub finished_at: f64,
}

/// The plan of a sweep, stored so reports know what is still to come.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PlanFile {
    pub name: String,
    pub description: String,
    pub sweep_file: String,
    /// Swept parameter keys, in order.
    pub params: Vec<String>,
    pub runs: Vec<RunSpec>,
}

/// Marks a run as started; a run with it and without `result.json` is running or was
/// interrupted.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Started {
    pub host: String,
    pub pid: u32,
}

pub fn runs_dir(out: &Path) -> PathBuf {
    out.join("runs")
}

pub fn run_dir(out: &Path, id: &str) -> PathBuf {
    runs_dir(out).join(id)
}

pub fn result_path(out: &Path, id: &str) -> PathBuf {
    run_dir(out, id).join("result.json")
}

fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<(), String> {
    let text = serde_json::to_string_pretty(v).map_err(|e| e.to_string())?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    slam_io::atomic_write(path, text.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

pub fn write_plan(out: &Path, plan: &PlanFile) -> Result<(), String> {
    write_json(&out.join("sweep.json"), plan)
}

pub fn write_started(out: &Path, id: &str, s: &Started) -> Result<(), String> {
    write_json(&run_dir(out, id).join("started.json"), s)
}

/// Stores a finished run atomically: after this, reruns skip it.
pub fn write_record(out: &Path, r: &RunRecord) -> Result<(), String> {
    write_json(&result_path(out, &r.run.id), r)
}

pub fn read_record(out: &Path, id: &str) -> Option<RunRecord> {
    read_json(&result_path(out, id)).ok()
}

/// Everything stored in an output directory.
pub struct Stored {
    pub dir: PathBuf,
    pub plan: Option<PlanFile>,
    pub records: Vec<RunRecord>,
    /// Runs started and not finished (running, or interrupted).
    pub started: Vec<String>,
}

/// Reads an output directory. Unreadable result files are errors (they are written
/// atomically, so one that does not parse was not written by a sweep).
pub fn load(dir: &Path) -> Result<Stored, String> {
    let plan_path = dir.join("sweep.json");
    let plan = if plan_path.exists() {
        Some(read_json::<PlanFile>(&plan_path)?)
    } else {
        None
    };
    let runs = runs_dir(dir);
    if plan.is_none() && !runs.is_dir() {
        return Err(format!(
            "{}: not a sweep output directory (no sweep.json, no runs/)",
            dir.display()
        ));
    }
    let mut records = Vec::new();
    let mut started = Vec::new();
    if runs.is_dir() {
        let mut entries: Vec<_> = std::fs::read_dir(&runs)
            .map_err(|e| format!("{}: {e}", runs.display()))?
            .filter_map(Result::ok)
            .collect();
        entries.sort_by_key(|e| e.file_name());
        for e in entries {
            let p = e.path();
            let result = p.join("result.json");
            if result.exists() {
                records.push(read_json::<RunRecord>(&result)?);
            } else if p.join("started.json").exists() {
                started.push(e.file_name().to_string_lossy().into_owned());
            }
        }
    }
    Ok(Stored {
        dir: dir.to_path_buf(),
        plan,
        records,
        started,
    })
}
