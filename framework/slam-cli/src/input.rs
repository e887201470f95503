//! What a run reads: a log file, or the simulator.

use std::path::{Path, PathBuf};

use slam_core::StampedPose;
use slam_io::{Log, ReadOptions, prepare, read_raw};

/// A loaded input, with ground truth when the simulator made it.
pub struct Input {
    pub log: Log,
    pub ground_truth: Option<Vec<StampedPose>>,
    /// As given on the command line (or `sim:office`).
    pub spec: String,
}

/// `None` or `sim` → the default simulated world; `sim:NAME` → a built-in world;
/// `sim:FILE.toml` → a simulator configuration; anything else → a log file or directory.
///
/// The log is read as recorded, `faults` (if any) are injected into it — they model the
/// sensors — and then the reader's corrections run on what the pipeline would get
/// ([`slam_io::prepare`]: the detections, which see the faults, and `max_scans`).
pub fn load(
    spec: Option<&str>,
    read: &ReadOptions,
    seed: u64,
    faults: Option<&slam_faults::FaultSpec>,
) -> Result<Input, String> {
    let spec = spec.unwrap_or("sim").to_owned();
    let (mut log, ground_truth) = if spec == "sim" || spec.starts_with("sim:") {
        let what = spec.strip_prefix("sim:").unwrap_or("office");
        let mut cfg = if what.ends_with(".toml") {
            slam_sim::SimConfig::from_toml_file(Path::new(what)).map_err(|e| e.to_string())?
        } else {
            if slam_sim::World::builtin(what).is_none() {
                return Err(format!(
                    "unknown simulated world `{what}`; built-in worlds: {}",
                    slam_sim::World::names().join(", ")
                ));
            }
            slam_sim::SimConfig {
                world: what.to_owned(),
                ..Default::default()
            }
        };
        cfg.seed = seed;
        let sim = slam_sim::simulate(&cfg).map_err(|e| e.to_string())?;
        (sim.log, Some(sim.ground_truth))
    } else {
        let path = PathBuf::from(&spec);
        if !path.exists() {
            return Err(slam_core::datasets::missing_file("--input", &path));
        }
        let log = read_raw(&path, read).map_err(|e| e.to_string())?;
        (log, None)
    };
    if let Some(f) = faults {
        slam_faults::apply(&mut log, f, seed).map_err(|e| e.to_string())?;
    }
    prepare(&mut log, read).map_err(|e| e.to_string())?;
    // Ground truth up to the last scan read (faults may have dropped scans; poses are paired
    // by stamp).
    let ground_truth = ground_truth.map(|gt: Vec<StampedPose>| {
        let last = log.scans.last().map_or(f64::NEG_INFINITY, |s| s.stamp);
        gt.into_iter().filter(|p| p.stamp <= last).collect()
    });
    Ok(Input {
        log,
        ground_truth,
        spec,
    })
}
