//! What a run leaves in its output directory, and `run.json`.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;
use slam_core::grid::Raster;
use slam_core::{Pose2, StageKind, StampedPose};
use slam_engine::RunOutput;
use slam_eval::{
    Alignment, AteOptions, AteReport, DeltaUnit, Relation, RelationError, RelationsOptions,
    RelationsReport, RelationsVariant, RpeOptions, RpeReport, aggregate, evaluate_ate,
    evaluate_relations, evaluate_rpe, read_relations, relation_errors,
};
use slam_host::Registry;
use slam_io::{
    MapMode, OccupancyImage, atomic_write, write_map_png, write_map_server, write_map_server_mode,
    write_tum,
};
use slam_pipeline::ResolvedPipeline;

use crate::input::Input;

#[derive(Serialize, Default)]
pub struct Evaluation {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub relations_file: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub relations_freiburg: Option<RelationsReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub relations_cartographer: Option<RelationsReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ate: Option<AteReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rpe: Option<RpeReport>,
}

impl Evaluation {
    /// Both (or one) relations-metric variants against a relations file. The relations are
    /// motions of the laser: `laser_offset` (the log's mounting of the laser on the base)
    /// moves the trajectory's base poses there (docs/evaluation.md, "Which frame").
    pub fn add_relations(
        &mut self,
        traj: &[StampedPose],
        file: &Path,
        freiburg: bool,
        cartographer: bool,
        laser_offset: Pose2,
    ) -> Result<(), String> {
        let rels = read_relations(file).map_err(|e| e.to_string())?;
        self.add_read_relations(traj, &rels, file, freiburg, cartographer, laser_offset);
        Ok(())
    }

    /// [`Evaluation::add_relations`] with the relations already read from `file`. Returns the
    /// Freiburg variant's per-relation errors the report aggregates (empty without it).
    pub fn add_read_relations(
        &mut self,
        traj: &[StampedPose],
        rels: &[Relation],
        file: &Path,
        freiburg: bool,
        cartographer: bool,
        laser_offset: Pose2,
    ) -> Vec<RelationError> {
        let opts = RelationsOptions {
            sensor_offset: laser_offset,
            ..RelationsOptions::default()
        };
        self.relations_file = Some(file.display().to_string());
        let mut freiburg_errors = Vec::new();
        if freiburg {
            freiburg_errors = relation_errors(traj, rels, RelationsVariant::Freiburg, &opts);
            self.relations_freiburg = Some(aggregate(
                &freiburg_errors,
                RelationsVariant::Freiburg,
                &opts,
            ));
        }
        if cartographer {
            self.relations_cartographer = Some(evaluate_relations(
                traj,
                rels,
                RelationsVariant::Cartographer,
                &opts,
            ));
        }
        freiburg_errors
    }

    /// ATE, then RPE over `rpe_delta` metres of travel, against a ground-truth trajectory.
    pub fn add_ground_truth(
        &mut self,
        gt: &[StampedPose],
        traj: &[StampedPose],
        rpe_delta: f64,
    ) -> Result<(), String> {
        self.add_ground_truth_aligned(gt, traj, rpe_delta, Alignment::default(), None)
    }

    /// [`Evaluation::add_ground_truth`] with the alignment evo's flags would choose, fitted on
    /// the first `align_first` matched poses when given. RPE is invariant to a rigid
    /// alignment, so only a scale-correcting one is passed on to it.
    pub fn add_ground_truth_aligned(
        &mut self,
        gt: &[StampedPose],
        traj: &[StampedPose],
        rpe_delta: f64,
        alignment: Alignment,
        align_first: Option<usize>,
    ) -> Result<(), String> {
        let ate = AteOptions {
            alignment,
            align_first_n: align_first,
            ..AteOptions::default()
        };
        self.ate = Some(evaluate_ate(gt, traj, &ate).map_err(|e| e.to_string())?);
        let scaled = matches!(alignment, Alignment::Similarity | Alignment::ScaleOnly);
        let rpe = RpeOptions {
            delta: rpe_delta,
            delta_unit: DeltaUnit::Meters,
            alignment: if scaled { alignment } else { Alignment::None },
            align_first_n: if scaled { align_first } else { None },
            ..Default::default()
        };
        self.rpe = Some(evaluate_rpe(gt, traj, &rpe).map_err(|e| e.to_string())?);
        Ok(())
    }
}

#[derive(Serialize)]
pub struct StageReport {
    pub stage: &'static str,
    pub plugin: String,
    pub version: String,
    pub origin: String,
    pub params: serde_json::Map<String, serde_json::Value>,
    pub seconds: f64,
}

/// The loop-closure role of a run: its own keys and its steps, in order.
#[derive(Serialize)]
pub struct LoopClosureReport {
    /// Whether the pipeline wrote `[loop_closure]` (false: the store's default).
    pub written: bool,
    pub params: serde_json::Map<String, serde_json::Value>,
    pub steps: Vec<LoopClosureStepReport>,
}

#[derive(Serialize)]
pub struct LoopClosureStepReport {
    pub plugin: String,
    pub origin: String,
    pub params: serde_json::Map<String, serde_json::Value>,
}

#[derive(Serialize)]
pub struct InputReport {
    pub spec: String,
    pub source: String,
    pub scans: usize,
    pub odometry_samples: usize,
    pub duration_s: f64,
    pub laser_offset: Pose2,
    /// Input quirks looked for in the log: what was found, whether it was corrected, and the
    /// flag that overrides it (slam_io::detect).
    pub detections: Vec<DetectionReport>,
    pub notes: Vec<String>,
}

#[derive(Serialize)]
pub struct DetectionReport {
    pub quirk: String,
    pub mode: String,
    pub applied: bool,
    pub evidence: String,
    pub flag: String,
}

impl From<&slam_io::Detection> for DetectionReport {
    fn from(d: &slam_io::Detection) -> Self {
        DetectionReport {
            quirk: d.quirk.clone(),
            mode: d.mode.to_string(),
            applied: d.applied,
            evidence: d.evidence.clone(),
            flag: d.flag.clone(),
        }
    }
}

/// Who made a run, how and when: the first fields of `run.json`, also when the run failed.
#[derive(Serialize, Clone)]
pub struct Provenance {
    /// `ok`, or `failed` (then `error` says why and no other results are claimed).
    pub status: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// `slam` with its version and the commit it was built from.
    pub tool: String,
    pub command_line: Vec<String>,
    /// When the run started (UTC, RFC 3339).
    pub started_at: String,
    pub host: String,
    /// rayon's worker threads (results do not depend on it).
    pub threads: usize,
    /// The unit of every figure in this file, by kind of figure.
    pub units: Units,
}

/// The units of run.json's figures. Poses keep radians (TUM files, the pipelines' own
/// parameters); error statistics follow evo and the relations papers and are in degrees.
#[derive(Serialize, Clone)]
pub struct Units {
    pub lengths: &'static str,
    pub pose_headings: &'static str,
    pub rotation_errors: &'static str,
    pub squared_rotation_errors: &'static str,
    pub times: &'static str,
    pub memory: &'static str,
}

impl Default for Units {
    fn default() -> Self {
        Units {
            lengths: "m (positions, ranges, translation errors; `translation_sq`: m²)",
            pose_headings: "rad (`theta` of every pose and of `laser_offset`)",
            rotation_errors: "deg (`rotation`, `rotation_abs` of relations, ATE and RPE)",
            squared_rotation_errors: "deg² (`rotation_sq`)",
            times: "s (`*_s`, `*_seconds`, stamps)",
            memory: "MiB (`peak_memory_mib`)",
        }
    }
}

impl Provenance {
    pub fn new(started_at: std::time::SystemTime) -> Provenance {
        Provenance {
            status: "ok",
            error: None,
            tool: format!("slam {}", crate::version()),
            command_line: std::env::args().collect(),
            started_at: humantime::format_rfc3339_seconds(started_at).to_string(),
            host: host_name(),
            threads: rayon::current_num_threads(),
            units: Units::default(),
        }
    }
}

/// The machine's name, as run.json, sweep records and sweep locks give it.
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_owned())
        .ok()
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown".to_owned())
}

/// The files a run writes into its directory (run.json last).
pub const RUN_OUTPUTS: [&str; 11] = [
    "trajectory.tum",
    "trajectory_online.tum",
    "ground_truth.tum",
    "map.pgm",
    "map.yaml",
    "map.png",
    "map_scale.png",
    "map_scale.yaml",
    "map_raw.pgm",
    "map_raw.yaml",
    "run.json",
];

/// Removes what an earlier run left in `dir`, so that a run that fails cannot leave the
/// directory looking like a success. `run.json` goes first: it is what marks a finished run.
pub fn clear_outputs(dir: &Path) -> Result<(), String> {
    if !dir.is_dir() {
        return Ok(());
    }
    for f in RUN_OUTPUTS.iter().rev() {
        let p = dir.join(f);
        match std::fs::remove_file(&p) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(format!(
                    "{}: cannot remove an earlier run's output: {e}",
                    p.display()
                ));
            }
        }
    }
    Ok(())
}

/// `run.json` of a failed run: its provenance, `"status": "failed"` and the error.
pub fn write_failed_run_json(
    dir: &Path,
    provenance: &Provenance,
    error: &str,
) -> Result<(), String> {
    let mut p = provenance.clone();
    p.status = "failed";
    p.error = Some(error.to_owned());
    write_json(dir, &p)
}

#[derive(Serialize)]
pub struct RunReport {
    #[serde(flatten)]
    pub provenance: Provenance,
    pub pipeline_name: String,
    pub pipeline_files: Vec<String>,
    /// The pipeline with every default filled in, as a TOML file that reproduces the run.
    pub pipeline_toml: String,
    /// What `slam check` warns about the pipeline (docs/compatibility.md), one line each.
    pub pipeline_warnings: Vec<String>,
    pub stages: Vec<StageReport>,
    /// The map store's loop closure (`[loop_closure]`), if it closes loops.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loop_closure: Option<LoopClosureReport>,
    pub seed: u64,
    pub input: InputReport,
    pub scans: usize,
    pub processed_scans: usize,
    pub beams_invalid: usize,
    pub beams_no_return: usize,
    /// Of `beams_no_return`: hits at or beyond the run's `[scan_matcher] range_limit`
    /// (docs/reliability.md).
    pub beams_beyond_range_limit: usize,
    pub optimizations: usize,
    /// `[optimizer] certify`: the certificate of each optimisation's result.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub certificates: Vec<CertificateReport>,
    pub map_store_stats: serde_json::Map<String, serde_json::Value>,
    /// The tracker's statistics, e.g. `odometry_clamped`: processed intervals whose odometry
    /// implied an impossible change of speed and was clamped (slam-motion).
    pub tracker_stats: serde_json::Map<String, serde_json::Value>,
    /// Matches that scored far below the run's usual and were retried from other motion
    /// guesses (`[scan_matcher] retry_below`): how many, how many found a better pose, how
    /// many stayed low.
    pub match_stats: serde_json::Map<String, serde_json::Value>,
    /// The engine's run over the log.
    pub run_seconds: f64,
    /// Everything, including reading the input and writing results.
    pub wall_seconds: f64,
    pub real_time_factor: f64,
    pub seconds_per_processed_scan: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peak_memory_mib: Option<f64>,
    pub outputs: Vec<String>,
    pub evaluation: Evaluation,
}

/// One optimisation's certificate in `run.json`.
#[derive(Serialize)]
pub struct CertificateReport {
    /// Index of the optimisation (0 = first).
    pub optimization: usize,
    pub nodes: usize,
    pub edges: usize,
    /// Whether the applied result is certified globally optimal.
    pub certified: bool,
    /// F at the applied result: Σ τ‖tⱼ − tᵢ − Rᵢt̃‖² + Ω_θθ (2 sin(eθ/2))².
    pub objective: f64,
    /// The dual lower bound Σ tr Λᵢ (valid when `psd`).
    pub dual_bound: f64,
    pub gap: f64,
    /// Smallest eigenvalue estimate of the certificate matrix S.
    pub lambda_min: f64,
    pub psd: bool,
    pub certify_seconds: f64,
    /// The configured optimizer's own result, when a fallback replaced it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub local: Option<CertificateFigures>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback: Option<FallbackReport>,
}

#[derive(Serialize)]
pub struct CertificateFigures {
    pub certified: bool,
    pub objective: f64,
    pub gap: f64,
    pub lambda_min: f64,
}

impl From<&slam_posegraph::certificate::Certificate> for CertificateFigures {
    fn from(c: &slam_posegraph::certificate::Certificate) -> Self {
        CertificateFigures {
            certified: c.certified,
            objective: c.objective,
            gap: c.gap,
            lambda_min: c.lambda_min,
        }
    }
}

#[derive(Serialize)]
pub struct FallbackReport {
    pub plugin: String,
    pub used: bool,
    pub seconds: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub result: Option<CertificateFigures>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl From<&slam_engine::OptimizationCertificate> for CertificateReport {
    fn from(o: &slam_engine::OptimizationCertificate) -> Self {
        let c = o.applied();
        let replaced = o.fallback.as_ref().is_some_and(|f| f.used);
        CertificateReport {
            optimization: o.optimization,
            nodes: o.nodes,
            edges: o.edges,
            certified: c.certified,
            objective: c.objective,
            dual_bound: c.dual_bound,
            gap: c.gap,
            lambda_min: c.lambda_min,
            psd: c.psd,
            certify_seconds: o.certify_seconds,
            local: replaced.then(|| (&o.local).into()),
            fallback: o.fallback.as_ref().map(|f| FallbackReport {
                plugin: f.plugin.clone(),
                used: f.used,
                seconds: f.seconds,
                result: f.certificate.as_ref().ok().map(Into::into),
                error: f.certificate.as_ref().err().cloned(),
            }),
        }
    }
}

pub(crate) fn json_value(v: &slam_core::params::ParamValue) -> serde_json::Value {
    use slam_core::params::ParamValue::*;
    match v {
        Float(x) => serde_json::json!(x),
        Int(x) => serde_json::json!(x),
        Bool(x) => serde_json::json!(x),
        Str(x) => serde_json::json!(x),
    }
}

/// Peak resident memory of this process, from /proc (Linux).
fn peak_memory_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

impl RunReport {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        provenance: Provenance,
        p: &ResolvedPipeline,
        registry: &Registry,
        seed: u64,
        input: &Input,
        out: &RunOutput,
        evaluation: Evaluation,
        run_seconds: f64,
        started: Instant,
        outputs: &[String],
    ) -> RunReport {
        let timings = out.timings.by_stage();
        let stages = p
            .stages
            .iter()
            .map(|s| StageReport {
                stage: s.kind.table(),
                plugin: s.plugin.clone(),
                version: s.info.version.clone(),
                origin: registry
                    .origin(s.kind, &s.plugin)
                    .map(|o| o.to_string())
                    .unwrap_or_default(),
                params: s
                    .params
                    .0
                    .iter()
                    .chain(&s.host.0)
                    .map(|(k, v)| (k.clone(), json_value(v)))
                    .collect(),
                seconds: timings
                    .iter()
                    .find(|(k, _)| *k == s.kind)
                    .map_or(0.0, |(_, d)| d.as_secs_f64()),
            })
            .collect();
        let log = &input.log;
        let duration = match (log.scans.first(), log.scans.last()) {
            (Some(a), Some(b)) => b.acquired - a.acquired,
            _ => 0.0,
        };
        RunReport {
            provenance,
            pipeline_name: p.name.clone(),
            pipeline_files: p.files.iter().map(|f| f.display().to_string()).collect(),
            pipeline_toml: p.to_toml_string(),
            pipeline_warnings: p.warnings.clone(),
            stages,
            loop_closure: p.loop_closure.as_ref().map(|lc| LoopClosureReport {
                written: lc.written,
                params: lc
                    .params
                    .0
                    .iter()
                    .map(|(k, v)| (k.clone(), json_value(v)))
                    .collect(),
                steps: lc
                    .step_stages(registry)
                    .unwrap_or_default()
                    .into_iter()
                    .map(|s| LoopClosureStepReport {
                        origin: registry
                            .origin(StageKind::ScanMatcher, &s.plugin)
                            .map(|o| o.to_string())
                            .unwrap_or_default(),
                        plugin: s.plugin,
                        params: s
                            .params
                            .0
                            .iter()
                            .map(|(k, v)| (k.clone(), json_value(v)))
                            .collect(),
                    })
                    .collect(),
            }),
            seed,
            input: InputReport {
                spec: input.spec.clone(),
                source: log.source.clone(),
                scans: log.scans.len(),
                odometry_samples: log.odometry.len(),
                duration_s: duration,
                laser_offset: log.laser_offset,
                detections: log.detections.iter().map(Into::into).collect(),
                notes: log.notes.clone(),
            },
            scans: out.scans,
            processed_scans: out.processed_scans,
            beams_invalid: out.beams_invalid,
            beams_no_return: out.beams_no_return,
            beams_beyond_range_limit: out.beams_beyond_range_limit,
            optimizations: out.optimizations.len(),
            certificates: out.certificates.iter().map(Into::into).collect(),
            map_store_stats: json_stats(&out.store_stats),
            tracker_stats: json_stats(&out.tracker_stats),
            match_stats: json_stats(&out.match_stats),
            run_seconds,
            wall_seconds: started.elapsed().as_secs_f64(),
            real_time_factor: if run_seconds > 0.0 {
                duration / run_seconds
            } else {
                0.0
            },
            seconds_per_processed_scan: run_seconds / out.processed_scans.max(1) as f64,
            peak_memory_mib: peak_memory_mib(),
            outputs: outputs.to_vec(),
            evaluation,
        }
    }
}

fn json_stats(stats: &[(String, f64)]) -> serde_json::Map<String, serde_json::Value> {
    stats
        .iter()
        .map(|(k, v)| (k.clone(), serde_json::json!(v)))
        .collect()
}

/// Writes trajectories and maps; returns the file names written. Every file is written
/// atomically, and `run.json` (written last, by [`write_run_json`]) marks a complete run.
///
/// The map is always written trinary (`map.pgm`, as `map_saver` writes it); each of
/// `map_modes` besides adds `map_<mode>.{png|pgm}` with its YAML (probabilities kept).
///
/// `map` is the run's map ([`RunOutput::map`], taken out of it): its cells become the image's
/// without a copy, since a large map's raster is the biggest buffer of the run's end.
pub fn write_outputs(
    dir: &Path,
    out: &RunOutput,
    map: Option<Raster>,
    ground_truth: Option<&[StampedPose]>,
    map_modes: &[MapMode],
) -> Result<Vec<String>, String> {
    let err = |f: &str, e: &dyn std::fmt::Display| format!("{}: {e}", dir.join(f).display());
    let img = map.map(OccupancyImage::from);
    // The preview PNG (rendered whole, then deflated) is the largest part of writing the
    // outputs: it goes to the second core while this one writes the trajectories and the
    // map_server files. Each file is the same as written one after the other; the list of
    // files and the first error keep that order.
    let (files, png) = rayon::join(
        || -> Result<Vec<String>, String> {
            let mut files = Vec::new();
            write_tum(&dir.join("trajectory.tum"), &out.trajectory)
                .map_err(|e| err("trajectory.tum", &e))?;
            files.push("trajectory.tum".to_owned());
            write_tum(&dir.join("trajectory_online.tum"), &out.trajectory_online)
                .map_err(|e| err("trajectory_online.tum", &e))?;
            files.push("trajectory_online.tum".to_owned());
            if let Some(gt) = ground_truth {
                write_tum(&dir.join("ground_truth.tum"), gt)
                    .map_err(|e| err("ground_truth.tum", &e))?;
                files.push("ground_truth.tum".to_owned());
            }
            if let Some(img) = &img {
                write_map_server(dir, "map", img).map_err(|e| err("map.pgm", &e))?;
                files.push("map.pgm".to_owned());
                files.push("map.yaml".to_owned());
                for &mode in map_modes.iter().filter(|&&m| m != MapMode::Trinary) {
                    let stem = format!("map_{}", mode.name());
                    let image = format!("{stem}.{}", mode.extension());
                    write_map_server_mode(dir, &stem, img, mode).map_err(|e| err(&image, &e))?;
                    files.push(image);
                    files.push(format!("{stem}.yaml"));
                }
            }
            Ok(files)
        },
        || -> Result<bool, String> {
            let Some(img) = &img else {
                return Ok(false);
            };
            let traj: Vec<Pose2> = out.trajectory.iter().map(|p| p.pose).collect();
            let gt: Vec<Pose2> = ground_truth
                .map(|g| g.iter().map(|p| p.pose).collect())
                .unwrap_or_default();
            let mut lines: Vec<(&str, &[Pose2], [u8; 3])> = Vec::new();
            if !gt.is_empty() {
                lines.push(("ground truth", &gt, [0, 160, 0]));
            }
            lines.push(("trajectory", &traj, [220, 30, 30]));
            write_map_png(&dir.join("map.png"), img, &lines).map_err(|e| err("map.png", &e))?;
            Ok(true)
        },
    );
    let mut files = files?;
    if png? {
        files.push("map.png".to_owned());
    }
    Ok(files)
}

pub fn write_run_json(dir: &Path, report: &RunReport) -> Result<(), String> {
    write_json(dir, report)
}

/// Writes `dir/run.json` atomically.
fn write_json(dir: &Path, value: &impl Serialize) -> Result<(), String> {
    let path = dir.join("run.json");
    let text = serde_json::to_string_pretty(value).map_err(|e| e.to_string())?;
    atomic_write(&path, text.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))
}
