//! Sweep files: the axes of a study, read strictly, with `file:line:column` errors.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

/// Which trajectory of a run is evaluated: the one after the final optimisation
/// (`trajectory.tum`) or each pose as it was known when its scan was processed
/// (`trajectory_online.tum`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Trajectory {
    Offline,
    Online,
}

impl Trajectory {
    pub fn name(self) -> &'static str {
        match self {
            Trajectory::Offline => "offline",
            Trajectory::Online => "online",
        }
    }

    pub fn file(self) -> &'static str {
        match self {
            Trajectory::Offline => "trajectory.tum",
            Trajectory::Online => "trajectory_online.tum",
        }
    }

    pub fn parse(s: &str) -> Option<Trajectory> {
        match s {
            "offline" => Some(Trajectory::Offline),
            "online" => Some(Trajectory::Online),
            _ => None,
        }
    }
}

/// One pipeline axis value.
#[derive(Clone, Debug)]
pub struct PipelineAxis {
    /// Column name in reports (default: the file stem).
    pub label: String,
    /// The pipeline file, as written in the sweep file (enters the run id).
    pub file_spec: String,
    /// The pipeline file, resolved against the sweep file's directory.
    pub file: PathBuf,
    /// What the file sets, with everything it extends
    /// ([`slam_pipeline::PipelineDoc::settings_text`]; enters the run id).
    pub settings: String,
    /// Fixed `stage.key=value` overrides of this pipeline.
    pub set: Vec<String>,
    /// Trajectories evaluated for this pipeline.
    pub trajectories: Vec<Trajectory>,
    /// The seeds this pipeline runs with: its own `seeds`, else the sweep's. A pipeline
    /// without a random stage gives the same trajectory for every seed and needs one.
    pub seeds: Vec<u64>,
}

/// `ground_truth` value that evaluates a log against the robot poses it records with its
/// scans (a corrected CARMEN log's trajectory; `slam run --ground-truth recorded`).
pub const RECORDED_POSES: &str = "recorded";

/// One dataset axis value.
#[derive(Clone, Debug)]
pub struct DatasetAxis {
    pub name: String,
    /// `sim`, `sim:WORLD`, or a resolved log path.
    pub input: String,
    pub relations: Option<PathBuf>,
    /// A TUM file, or [`RECORDED_POSES`].
    pub ground_truth: Option<PathBuf>,
    pub max_scans: Option<usize>,
    /// `--odometry-direction-from-twist=on` (true) or `=off` (false); unset: detected.
    pub odometry_direction_from_twist: Option<bool>,
    /// `--acquisition-order=on` (true) or `=off` (false); unset: detected.
    pub acquisition_order: Option<bool>,
    /// `--beam-angles=carmen` (true) or `=declared` (false); unset: detected.
    pub carmen_beam_angles: Option<bool>,
    /// Read with `--scan-delay` (seconds each scan was taken before its stamp).
    pub scan_delay: Option<f64>,
    /// Run with `--faults` (a fault file, docs/faults.md), resolved against the sweep file.
    pub faults: Option<PathBuf>,
    /// The clean dataset this one is compared with in the report's fault-ratio table.
    pub baseline: Option<String>,
    /// What defines the dataset as written in the sweep file (enters the run id, so that
    /// machines with different dataset roots agree on ids).
    pub key: String,
}

impl DatasetAxis {
    pub fn is_sim(&self) -> bool {
        self.input == "sim" || self.input.starts_with("sim:")
    }
}

/// A swept parameter: `stage.key` and its values (as `--set` value strings).
#[derive(Clone, Debug)]
pub struct ParamAxis {
    pub key: String,
    pub values: Vec<String>,
    /// Where the key is written in the sweep file (`line:column`), for errors found later.
    pub at: String,
}

/// A validated sweep file.
#[derive(Clone, Debug)]
pub struct Sweep {
    pub file: PathBuf,
    pub name: String,
    pub description: String,
    pub pipelines: Vec<PipelineAxis>,
    pub datasets: Vec<DatasetAxis>,
    /// Swept parameters; runs take their cross product (a grid), each pipeline that of the
    /// parameters that apply to it ([`crate::plan::plan_with`]).
    pub params: Vec<ParamAxis>,
    /// RPE delta, metres of travel.
    pub rpe_delta: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSweep {
    name: Option<String>,
    description: Option<String>,
    #[serde(default)]
    trajectories: Option<Spanned<Vec<Spanned<String>>>>,
    seeds: Option<Spanned<Vec<Spanned<i64>>>>,
    rpe_delta: Option<Spanned<f64>>,
    #[serde(default)]
    pipeline: Vec<Spanned<RawPipeline>>,
    #[serde(default)]
    dataset: Vec<Spanned<RawDataset>>,
    #[serde(default)]
    params: BTreeMap<Spanned<String>, Spanned<Vec<toml::Value>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPipeline {
    file: Spanned<String>,
    label: Option<String>,
    #[serde(default)]
    set: Vec<Spanned<String>>,
    trajectories: Option<Spanned<Vec<Spanned<String>>>>,
    seeds: Option<Spanned<Vec<Spanned<i64>>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDataset {
    name: Option<Spanned<String>>,
    input: Spanned<String>,
    relations: Option<Spanned<String>>,
    ground_truth: Option<Spanned<String>>,
    max_scans: Option<Spanned<i64>>,
    odometry_direction_from_twist: Option<bool>,
    acquisition_order: Option<bool>,
    carmen_beam_angles: Option<bool>,
    scan_delay: Option<Spanned<f64>>,
    faults: Option<Spanned<String>>,
    baseline: Option<Spanned<String>>,
}

/// Reads and validates a sweep file. Errors are one line: `file:line:column: message`.
pub fn read_sweep(path: &Path) -> Result<Sweep, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    parse_sweep(path, &text)
}

/// Byte offset → 1-based line and column.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, column)
}

struct Located<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Located<'_> {
    fn err(&self, span: std::ops::Range<usize>, msg: impl std::fmt::Display) -> String {
        let (l, c) = line_col(self.text, span.start);
        format!("{}:{l}:{c}: {msg}", self.path.display())
    }

    /// A path as written in the sweep file: `data:REL` and `${SLAM_DATA_DIR}` name the
    /// dataset root; other relative paths are relative to the sweep file.
    fn path(&self, s: &Spanned<String>) -> Result<PathBuf, String> {
        let raw = s.get_ref().as_str();
        let root = slam_core::datasets::dataset_root();
        let expanded = if let Some(rel) = raw.strip_prefix("data:") {
            root.join(rel)
        } else if raw.contains("${SLAM_DATA_DIR}") {
            PathBuf::from(raw.replace("${SLAM_DATA_DIR}", &root.to_string_lossy()))
        } else if raw.contains("${") {
            return Err(self.err(
                s.span(),
                format!("`{raw}`: only ${{SLAM_DATA_DIR}} is expanded"),
            ));
        } else {
            let p = PathBuf::from(raw);
            if p.is_relative() {
                self.path.parent().unwrap_or(Path::new(".")).join(p)
            } else {
                p
            }
        };
        if !expanded.exists() {
            let hint = if raw.starts_with("data:") || raw.contains("${SLAM_DATA_DIR}") {
                format!(" ({})", slam_core::datasets::MISSING_DATA_HINT)
            } else {
                String::new()
            };
            return Err(self.err(s.span(), format!("{} not found{hint}", expanded.display())));
        }
        Ok(expanded)
    }

    fn seeds(&self, seeds: &Spanned<Vec<Spanned<i64>>>) -> Result<Vec<u64>, String> {
        if seeds.get_ref().is_empty() {
            return Err(self.err(seeds.span(), "`seeds` must not be empty"));
        }
        let mut out = Vec::new();
        for s in seeds.get_ref() {
            if *s.get_ref() < 0 {
                return Err(self.err(s.span(), "seeds must be non-negative"));
            }
            let v = *s.get_ref() as u64;
            if out.contains(&v) {
                return Err(self.err(s.span(), format!("seed {v} twice")));
            }
            out.push(v);
        }
        Ok(out)
    }

    fn trajectories(&self, t: &Spanned<Vec<Spanned<String>>>) -> Result<Vec<Trajectory>, String> {
        if t.get_ref().is_empty() {
            return Err(self.err(t.span(), "`trajectories` must not be empty"));
        }
        let mut out = Vec::new();
        for s in t.get_ref() {
            let tr = Trajectory::parse(s.get_ref()).ok_or_else(|| {
                self.err(
                    s.span(),
                    format!(
                        "unknown trajectory `{}`; expected \"offline\" or \"online\"",
                        s.get_ref()
                    ),
                )
            })?;
            if out.contains(&tr) {
                return Err(self.err(s.span(), format!("trajectory `{}` twice", s.get_ref())));
            }
            out.push(tr);
        }
        Ok(out)
    }
}

/// TOML value → the string `--set stage.key=VALUE` takes.
fn override_value(v: &toml::Value) -> Option<String> {
    match v {
        toml::Value::String(s) => Some(s.clone()),
        toml::Value::Integer(_) | toml::Value::Float(_) | toml::Value::Boolean(_) => {
            Some(v.to_string())
        }
        _ => None,
    }
}

fn check_override(loc: &Located<'_>, span: std::ops::Range<usize>, s: &str) -> Result<(), String> {
    let ok = s
        .split_once('=')
        .and_then(|(k, _)| k.trim().split_once('.'))
        .is_some_and(|(st, key)| !st.is_empty() && !key.is_empty());
    if ok {
        Ok(())
    } else {
        Err(loc.err(span, format!("`{s}`: expected \"stage.key=value\"")))
    }
}

/// Parses a sweep file's text (`path` names it in errors and anchors relative paths).
pub fn parse_sweep(path: &Path, text: &str) -> Result<Sweep, String> {
    let loc = Located { path, text };
    let raw: RawSweep = toml::from_str(text).map_err(|e| {
        let msg = e.message().trim().replace('\n', " ");
        loc.err(e.span().unwrap_or(0..0), msg)
    })?;
    let whole = 0..0;
    let default_traj = match &raw.trajectories {
        Some(t) => loc.trajectories(t)?,
        None => vec![Trajectory::Offline],
    };
    if raw.pipeline.is_empty() {
        return Err(loc.err(
            whole,
            "no pipelines: add at least one [[pipeline]] table with `file = \"...\"`",
        ));
    }
    let mut pipelines: Vec<PipelineAxis> = Vec::new();
    for p in &raw.pipeline {
        let r = p.get_ref();
        let file = loc.path(&r.file)?;
        let settings = slam_pipeline::PipelineDoc::load(&file)
            .map_err(|e| e.to_string())?
            .settings_text();
        let label = r.label.clone().unwrap_or_else(|| {
            Path::new(r.file.get_ref())
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        });
        if pipelines.iter().any(|q| q.label == label) {
            return Err(loc.err(
                p.span(),
                format!("two pipelines labelled `{label}`; give one a different `label`"),
            ));
        }
        for s in &r.set {
            check_override(&loc, s.span(), s.get_ref())?;
        }
        let trajectories = match &r.trajectories {
            Some(t) => loc.trajectories(t)?,
            None => default_traj.clone(),
        };
        pipelines.push(PipelineAxis {
            label,
            file_spec: r.file.get_ref().clone(),
            file,
            settings,
            set: r.set.iter().map(|s| s.get_ref().clone()).collect(),
            trajectories,
            seeds: Vec::new(),
        });
    }
    if raw.dataset.is_empty() {
        return Err(loc.err(
            whole,
            "no datasets: add at least one [[dataset]] table with `input = \"...\"`",
        ));
    }
    let mut datasets: Vec<DatasetAxis> = Vec::new();
    for d in &raw.dataset {
        let r = d.get_ref();
        let spec = r.input.get_ref().as_str();
        let is_sim = spec == "sim" || spec.starts_with("sim:");
        let input = if let Some(cfg) = spec.strip_prefix("sim:").filter(|c| c.ends_with(".toml")) {
            // A simulator config is a file like any other: relative to the sweep file (the
            // key keeps it as written).
            let path = loc.path(&Spanned::new(r.input.span(), cfg.to_owned()))?;
            format!("sim:{}", path.display())
        } else if is_sim {
            spec.to_owned()
        } else {
            loc.path(&r.input)?.to_string_lossy().into_owned()
        };
        let relations = r.relations.as_ref().map(|s| loc.path(s)).transpose()?;
        // `recorded`: the poses the log records with its scans (`slam run --ground-truth`).
        let ground_truth = match &r.ground_truth {
            Some(s) if s.get_ref() == RECORDED_POSES => Some(PathBuf::from(RECORDED_POSES)),
            other => other.as_ref().map(|s| loc.path(s)).transpose()?,
        };
        if relations.is_some() && ground_truth.is_some() {
            return Err(loc.err(
                d.span(),
                "a dataset takes `relations` or `ground_truth`, not both",
            ));
        }
        if !is_sim && relations.is_none() && ground_truth.is_none() {
            return Err(loc.err(
                r.input.span(),
                format!("`{spec}` has no ground truth: add `relations` or `ground_truth`"),
            ));
        }
        let max_scans = match &r.max_scans {
            Some(m) if *m.get_ref() < 1 => {
                return Err(loc.err(m.span(), "`max_scans` must be at least 1"));
            }
            Some(m) => Some(*m.get_ref() as usize),
            None => None,
        };
        let scan_delay = match &r.scan_delay {
            Some(d) if !d.get_ref().is_finite() => {
                return Err(loc.err(d.span(), "`scan_delay` must be a finite number of seconds"));
            }
            Some(d) => Some(*d.get_ref()),
            None => None,
        };
        let name = match &r.name {
            Some(n) if n.get_ref().is_empty() || n.get_ref().contains(['/', ',']) => {
                return Err(loc.err(n.span(), "dataset `name` must be non-empty, without / or ,"));
            }
            Some(n) => n.get_ref().clone(),
            None if is_sim => spec.strip_prefix("sim:").unwrap_or("office").to_owned(),
            None => Path::new(spec)
                .file_name()
                .map(|s| {
                    s.to_string_lossy()
                        .split('.')
                        .next()
                        .unwrap_or("")
                        .to_owned()
                })
                .unwrap_or_default(),
        };
        if datasets.iter().any(|q| q.name == name) {
            return Err(loc.err(
                d.span(),
                format!("two datasets named `{name}`; give one a different `name`"),
            ));
        }
        let key = format!(
            "input={spec}\nrelations={}\nground_truth={}\nmax_scans={}",
            r.relations
                .as_ref()
                .map(|s| s.get_ref().as_str())
                .unwrap_or(""),
            r.ground_truth
                .as_ref()
                .map(|s| s.get_ref().as_str())
                .unwrap_or(""),
            max_scans.map(|n| n.to_string()).unwrap_or_default()
        ) + &[
            ("odometry_direction_from_twist", r.odometry_direction_from_twist),
            ("acquisition_order", r.acquisition_order),
            ("carmen_beam_angles", r.carmen_beam_angles),
        ]
        .iter()
        .filter_map(|(k, v)| v.map(|v| format!("\n{k}={v}")))
        .collect::<String>()
            // Input quirks are detected when a dataset does not set them; runs read the old
            // way (each unset option off) had other ids.
            + "\ninput_detection=auto"
            + &scan_delay
            .map(|d| format!("\nscan_delay={d}"))
            .unwrap_or_default();
        // The fault file as written and what it defines, so that an edited file makes new
        // runs; only when set, so that the ids of other datasets stay as they were.
        let (key, faults) = match &r.faults {
            Some(f) => {
                let path = loc.path(f)?;
                let spec = slam_faults::FaultSpec::from_file(&path).map_err(|e| e.to_string())?;
                let key = format!(
                    "{key}\nfaults={}\nfaults_spec={}",
                    f.get_ref(),
                    spec.canonical()
                );
                (key, Some(path))
            }
            None => (key, None),
        };
        datasets.push(DatasetAxis {
            key,
            name,
            input,
            relations,
            ground_truth,
            max_scans,
            odometry_direction_from_twist: r.odometry_direction_from_twist,
            acquisition_order: r.acquisition_order,
            carmen_beam_angles: r.carmen_beam_angles,
            scan_delay,
            faults,
            baseline: r.baseline.as_ref().map(|b| b.get_ref().clone()),
        });
    }
    // A baseline names another dataset of this sweep (the report divides by its errors).
    for (d, r) in datasets.iter().zip(&raw.dataset) {
        if let Some(b) = &r.get_ref().baseline
            && (b.get_ref() == &d.name || !datasets.iter().any(|q| &q.name == b.get_ref()))
        {
            let names: Vec<&str> = datasets
                .iter()
                .filter(|q| q.name != d.name)
                .map(|q| q.name.as_str())
                .collect();
            return Err(loc.err(
                b.span(),
                format!(
                    "`baseline = \"{}\"` must name another dataset of this sweep ({})",
                    b.get_ref(),
                    names.join(", ")
                ),
            ));
        }
    }
    let Some(seeds) = &raw.seeds else {
        return Err(loc.err(whole, "missing `seeds = [...]`"));
    };
    let seed_list = loc.seeds(seeds)?;
    for (p, r) in pipelines.iter_mut().zip(&raw.pipeline) {
        p.seeds = match &r.get_ref().seeds {
            Some(own) => loc.seeds(own)?,
            None => seed_list.clone(),
        };
    }
    let mut params = Vec::new();
    for (k, vals) in &raw.params {
        let key = k.get_ref();
        // `stage.key`, or a key of a chain's step: `scan_matcher.steps.N.key`.
        let ok = key.split_once('.').is_some_and(|(s, n)| {
            let parts: Vec<&str> = n.split('.').collect();
            !s.is_empty()
                && parts.iter().all(|p| !p.is_empty())
                && match parts.len() {
                    1 => true,
                    3 => parts[1].bytes().all(|b| b.is_ascii_digit()),
                    _ => false,
                }
        });
        if !ok {
            return Err(loc.err(
                k.span(),
                format!(
                    "parameter `{key}`: expected \"stage.key\" (or \"scan_matcher.steps.N.key\" for a step of a chain)"
                ),
            ));
        }
        if vals.get_ref().is_empty() {
            return Err(loc.err(vals.span(), format!("parameter `{key}` has no values")));
        }
        let mut values = Vec::new();
        for v in vals.get_ref() {
            let s = override_value(v).ok_or_else(|| {
                loc.err(
                    vals.span(),
                    format!("parameter `{key}`: values must be numbers, booleans or strings"),
                )
            })?;
            if values.contains(&s) {
                return Err(loc.err(vals.span(), format!("parameter `{key}`: value {s} twice")));
            }
            values.push(s);
        }
        let (line, column) = line_col(text, k.span().start);
        params.push(ParamAxis {
            key: key.clone(),
            values,
            at: format!("{line}:{column}"),
        });
    }
    let rpe_delta = match &raw.rpe_delta {
        Some(d) if !(d.get_ref().is_finite() && *d.get_ref() > 0.0) => {
            return Err(loc.err(d.span(), "`rpe_delta` must be positive"));
        }
        Some(d) => *d.get_ref(),
        None => 1.0,
    };
    Ok(Sweep {
        file: path.to_path_buf(),
        name: raw.name.unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        }),
        description: raw.description.unwrap_or_default(),
        pipelines,
        datasets,
        params,
        rpe_delta,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Sweep, String> {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("p.toml"), "").unwrap();
        let path = dir.path().join("s.toml");
        parse_sweep(&path, text).map(|mut s| {
            s.file = PathBuf::from("s.toml");
            s
        })
    }

    const BASE: &str = "seeds = [1, 2]\n[[pipeline]]\nfile = \"p.toml\"\n[[dataset]]\ninput = \"sim:office\"\nmax_scans = 10\n";

    #[test]
    fn recorded_ground_truth_is_a_word_not_a_path() {
        let base = BASE.replace("input = \"sim:office\"", "input = \".\"");
        let s = parse(&base.replace(
            "max_scans = 10\n",
            "max_scans = 10\nground_truth = \"recorded\"\n",
        ))
        .unwrap();
        assert_eq!(
            s.datasets[0].ground_truth.as_deref(),
            Some(Path::new(RECORDED_POSES))
        );
        let e = parse(&base.replace(
            "max_scans = 10\n",
            "max_scans = 10\nground_truth = \"recorded.tum\"\n",
        ))
        .unwrap_err();
        assert!(e.contains("recorded.tum"), "{e}");
    }

    #[test]
    fn a_valid_sweep_has_its_axes() {
        let s = parse(&format!(
            "{BASE}[params]\n\"scan_matcher.sigma_xy\" = [0.05, 0.1]\n\"cell_model.span\" = [1, 3]\n"
        ))
        .unwrap();
        assert_eq!(s.pipelines[0].label, "p");
        assert_eq!(s.pipelines[0].trajectories, vec![Trajectory::Offline]);
        assert_eq!(s.datasets[0].name, "office");
        assert_eq!(s.datasets[0].max_scans, Some(10));
        assert_eq!(s.pipelines[0].seeds, vec![1, 2]);
        assert_eq!(s.params.len(), 2);
        assert_eq!(s.params[1].values, vec!["0.05", "0.1"]);
        // 2 × 2 parameter grid × 2 seeds.
        assert_eq!(crate::plan::plan(&s).len(), 8);
    }

    #[test]
    fn a_changed_pipeline_file_or_parent_gives_new_run_ids() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.toml");
        let ids = |base: &str, child: &str| {
            std::fs::write(dir.path().join("base.toml"), base).unwrap();
            std::fs::write(dir.path().join("p.toml"), child).unwrap();
            let s = parse_sweep(&path, BASE).unwrap();
            crate::plan::plan(&s)
                .into_iter()
                .map(|r| r.id)
                .collect::<Vec<_>>()
        };
        let child = "extends = \"base.toml\"\n[tracker]\nmin_travel = 0.2\n";
        let first = ids("[tracker]\nplugin = \"odometry\"\n", child);
        // A comment is not a change; a value, here or in the parent, is.
        assert_eq!(
            first,
            ids(
                "[tracker]\nplugin = \"odometry\"\n",
                &format!("# note\n{child}")
            )
        );
        let changed = ids(
            "[tracker]\nplugin = \"odometry\"\n",
            &child.replace("0.2", "0.0"),
        );
        let parent = ids("[tracker]\nplugin = \"sampled\"\n", child);
        for other in [&changed, &parent] {
            assert!(
                first.iter().all(|id| !other.contains(id)),
                "{first:?} {other:?}"
            );
        }
        // A file that cannot be read is the sweep file's error.
        std::fs::write(dir.path().join("p.toml"), "trackr = 1\n").unwrap();
        let e = parse_sweep(&path, BASE).unwrap_err();
        assert!(e.contains("p.toml:1:1") && e.contains("trackr"), "{e}");
    }

    #[test]
    fn a_pipeline_may_run_its_own_seeds() {
        let s = parse(&format!(
            "{BASE}[[pipeline]]\nfile = \"p.toml\"\nlabel = \"fixed\"\nseeds = [7]\n"
        ))
        .unwrap();
        assert_eq!(s.pipelines[0].seeds, vec![1, 2]);
        assert_eq!(s.pipelines[1].seeds, vec![7]);
        let runs = crate::plan::plan(&s);
        let fixed: Vec<u64> = runs
            .iter()
            .filter(|r| r.pipeline == "fixed")
            .map(|r| r.seed)
            .collect();
        assert_eq!((runs.len(), fixed), (3, vec![7]));
        // The run's hash does not depend on where its seed came from.
        let shared = crate::plan::plan(&parse(&BASE.replace("[1, 2]", "[7]")).unwrap());
        let hash = |id: &str| id.rsplit("--").next().unwrap().to_owned();
        let fixed_id = &runs.iter().find(|r| r.pipeline == "fixed").unwrap().id;
        assert_eq!(hash(fixed_id), hash(&shared[0].id));
        error_at(
            &format!("{BASE}[[pipeline]]\nfile = \"p.toml\"\nlabel = \"x\"\nseeds = []\n"),
            10,
            "must not be empty",
        );
    }

    /// The sweep `BASE` as it is and with `line` added to its dataset, each with its first
    /// planned run. Checks what every dataset option must keep: unset, the dataset key (and
    /// so the ids of stored runs) is what it was before the option existed (`word` is not in
    /// it); set, the run id changes.
    fn without_and_with(
        line: &str,
        word: &str,
    ) -> ((Sweep, crate::plan::RunSpec), (Sweep, crate::plan::RunSpec)) {
        let plain = parse(BASE).unwrap();
        let with =
            parse(&BASE.replace("max_scans = 10\n", &format!("max_scans = 10\n{line}\n"))).unwrap();
        assert!(
            !plain.datasets[0].key.contains(word),
            "{}",
            plain.datasets[0].key
        );
        let (a, b) = (
            crate::plan::plan(&plain).remove(0),
            crate::plan::plan(&with).remove(0),
        );
        assert_ne!(a.id, b.id);
        ((plain, a), (with, b))
    }

    #[test]
    fn the_twist_direction_repair_is_part_of_the_dataset() {
        let ((plain, _), (twist, run)) =
            without_and_with("odometry_direction_from_twist = true", "twist");
        assert_eq!(plain.datasets[0].odometry_direction_from_twist, None);
        assert_eq!(twist.datasets[0].odometry_direction_from_twist, Some(true));
        assert_eq!(run.odometry_direction_from_twist, Some(true));
        let (_, (off, run)) = without_and_with("odometry_direction_from_twist = false", "twist");
        assert_eq!(off.datasets[0].odometry_direction_from_twist, Some(false));
        assert_eq!(run.odometry_direction_from_twist, Some(false));
    }

    #[test]
    fn acquisition_order_is_part_of_the_dataset() {
        let ((plain, _), (ordered, run)) =
            without_and_with("acquisition_order = true", "acquisition");
        assert_eq!(plain.datasets[0].acquisition_order, None);
        assert_eq!(ordered.datasets[0].acquisition_order, Some(true));
        assert_eq!(run.acquisition_order, Some(true));
        let (_, (off, _)) = without_and_with("acquisition_order = false", "acquisition");
        assert_eq!(off.datasets[0].acquisition_order, Some(false));
    }

    #[test]
    fn carmen_beam_angles_are_part_of_the_dataset() {
        let ((plain, _), (carmen, run)) = without_and_with("carmen_beam_angles = true", "carmen");
        assert_eq!(plain.datasets[0].carmen_beam_angles, None);
        assert_eq!(carmen.datasets[0].carmen_beam_angles, Some(true));
        assert_eq!(run.carmen_beam_angles, Some(true));
        let (_, (declared, _)) = without_and_with("carmen_beam_angles = false", "carmen");
        assert_eq!(declared.datasets[0].carmen_beam_angles, Some(false));
    }

    #[test]
    fn a_scan_delay_is_part_of_the_dataset() {
        let ((plain, _), (delayed, run)) = without_and_with("scan_delay = 0.15", "scan_delay");
        assert_eq!(plain.datasets[0].scan_delay, None);
        assert_eq!(delayed.datasets[0].scan_delay, Some(0.15));
        assert_eq!(run.scan_delay, Some(0.15));
        error_at(
            &BASE.replace("max_scans = 10\n", "max_scans = 10\nscan_delay = nan\n"),
            7,
            "scan_delay",
        );
    }

    fn error_at(text: &str, line: usize, needle: &str) {
        let e = parse(text).expect_err("invalid sweep");
        assert!(!e.contains('\n'), "one line: {e}");
        assert!(
            e.contains(&format!("s.toml:{line}:")) && e.contains(needle),
            "expected line {line} and `{needle}` in: {e}"
        );
    }

    #[test]
    fn errors_name_file_and_line() {
        error_at(&format!("{BASE}colour = 1\n"), 7, "unknown field `colour`");
        error_at(
            "seeds = [1]\n[[pipeline]]\nfile = \"missing.toml\"\n",
            3,
            "missing.toml not found",
        );
        error_at(
            &BASE.replace("max_scans = 10", "max_scans = 0"),
            6,
            "at least 1",
        );
        error_at(&BASE.replace("[1, 2]", "[1, 1]"), 1, "seed 1 twice");
        error_at(
            &format!("trajectories = [\"offline\", \"sideways\"]\n{BASE}"),
            1,
            "unknown trajectory `sideways`",
        );
        error_at(&format!("{BASE}[params]\nsigma = [1]\n"), 8, "stage.key");
        error_at(
            &format!("{BASE}[params]\n\"a.b\" = []\n"),
            8,
            "has no values",
        );
        error_at(&BASE.replace("sim:office", "log.bag"), 5, "not found");
        error_at("seeds = [1]\n", 1, "no pipelines");
        error_at(
            &format!("{BASE}[[dataset]]\ninput = \"sim:office\"\n"),
            7,
            "two datasets named `office`",
        );
        error_at("seeds = [1\n", 1, "");
    }

    #[test]
    fn data_paths_resolve_under_the_dataset_root() {
        let e = parse(&BASE.replace(
            "input = \"sim:office\"",
            "input = \"data:no/such.bag\"\nrelations = \"data:no/such.relations\"",
        ))
        .expect_err("missing data");
        assert!(e.contains("SLAM_DATA_DIR"), "{e}");
    }
}

#[cfg(test)]
mod fault_dataset_tests {
    use super::*;

    const SWEEP: &str = "seeds = [1]\n[[pipeline]]\nfile = \"p.toml\"\n[[dataset]]\ninput = \"sim:office\"\nmax_scans = 10\n[[dataset]]\nname = \"stalled\"\ninput = \"sim:office\"\nmax_scans = 10\nfaults = \"faults/stall.toml\"\nbaseline = \"office\"\n";

    /// The sweep `text` in a directory with `p.toml` and `faults/stall.toml` = `faults`.
    fn parse_with(text: &str, faults: &str) -> (tempfile::TempDir, Result<Sweep, String>) {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("p.toml"), "").unwrap();
        std::fs::create_dir(dir.path().join("faults")).unwrap();
        std::fs::write(dir.path().join("faults/stall.toml"), faults).unwrap();
        let s = parse_sweep(&dir.path().join("s.toml"), text);
        (dir, s)
    }

    fn ids(faults: &str) -> Vec<String> {
        let (_dir, s) = parse_with(SWEEP, faults);
        crate::plan::plan(&s.unwrap())
            .into_iter()
            .map(|r| r.id)
            .collect()
    }

    const STALL: &str = "[[fault]]\nkind = \"odometry_stall\"\n";

    #[test]
    fn faults_and_baseline_are_parsed_and_the_faults_enter_the_run_id() {
        let (dir, s) = parse_with(SWEEP, STALL);
        let s = s.unwrap();
        let (clean, stalled) = (&s.datasets[0], &s.datasets[1]);
        assert_eq!(
            (clean.faults.as_ref(), clean.baseline.as_ref()),
            (None, None)
        );
        assert_eq!(stalled.faults, Some(dir.path().join("faults/stall.toml")));
        assert_eq!(stalled.baseline.as_deref(), Some("office"));
        // The file as written and what it defines; a clean dataset's key has neither.
        assert!(
            stalled.key.contains("\nfaults=faults/stall.toml\n"),
            "{}",
            stalled.key
        );
        assert!(
            stalled.key.contains("odometry_stall at=turns count=3"),
            "{}",
            stalled.key
        );
        assert!(!clean.key.contains("faults"), "{}", clean.key);
        let runs = crate::plan::plan(&s);
        assert_eq!(
            runs[1].faults.as_deref(),
            Some(dir.path().join("faults/stall.toml").to_str().unwrap())
        );
        assert_eq!(runs[1].baseline.as_deref(), Some("office"));
        assert_ne!(runs[0].id.split("--").last(), runs[1].id.split("--").last());

        // A changed fault makes new ids; a comment or a default written out does not.
        let first = ids(STALL);
        assert_eq!(
            first,
            ids(&format!("# hides turns\n{STALL}duration = 0.8\n"))
        );
        let longer = ids(&format!("{STALL}duration = 1.5\n"));
        assert_eq!(first[0], longer[0], "the clean dataset keeps its id");
        assert_ne!(first[1], longer[1]);
        // The baseline only labels the report: the run computes the same without it.
        let (_d, unlabelled) = parse_with(&SWEEP.replace("baseline = \"office\"\n", ""), STALL);
        let unlabelled: Vec<String> = crate::plan::plan(&unlabelled.unwrap())
            .into_iter()
            .map(|r| r.id)
            .collect();
        assert_eq!(first, unlabelled);
    }

    #[test]
    fn bad_faults_or_baselines_are_one_line_errors() {
        let (_d, e) = parse_with(SWEEP, "[[fault]]\nkind = \"odometry_stall\"\ndx = 1\n");
        let e = e.unwrap_err();
        assert!(
            e.contains("stall.toml:3:") && e.contains("`dx`") && !e.contains('\n'),
            "{e}"
        );
        let (_d, e) = parse_with(
            &SWEEP.replace("baseline = \"office\"", "baseline = \"lab\""),
            STALL,
        );
        let e = e.unwrap_err();
        assert!(
            e.contains("s.toml:12:") && e.contains("lab") && e.contains("office"),
            "{e}"
        );
        let (_d, e) = parse_with(
            &SWEEP.replace("baseline = \"office\"", "baseline = \"stalled\""),
            STALL,
        );
        assert!(e.unwrap_err().contains("another dataset"));
        let (_d, e) = parse_with(
            &SWEEP.replace("faults/stall.toml", "faults/none.toml"),
            STALL,
        );
        assert!(e.unwrap_err().contains("s.toml:11:"));
    }
}
