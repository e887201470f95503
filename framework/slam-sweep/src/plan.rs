//! The runs of a sweep: the cross product of its axes, with stable, content-derived ids.

use serde::{Deserialize, Serialize};

use crate::spec::{PipelineAxis, Sweep, Trajectory};

/// One planned run: a pipeline with overrides on a dataset with a seed.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunSpec {
    /// Stable id: readable axis values and a hash of everything that defines the run.
    pub id: String,
    pub pipeline: String,
    pub pipeline_file: String,
    pub dataset: String,
    pub input: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relations: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_truth: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_scans: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub odometry_direction_from_twist: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub acquisition_order: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub carmen_beam_angles: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scan_delay: Option<f64>,
    /// The fault file the run injects (`--faults`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub faults: Option<String>,
    /// The dataset the report compares this one with (fault ratios); not in the run id, as
    /// it does not change what the run computes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub baseline: Option<String>,
    /// The swept parameters' values, `(stage.key, value)`, in the sweep file's order.
    pub params: Vec<(String, String)>,
    /// Every `--set` of the run: the pipeline's fixed ones, then the swept ones.
    pub overrides: Vec<String>,
    pub seed: u64,
    pub trajectories: Vec<String>,
    /// Position on each axis (pipeline, dataset, parameter combination, seed), for ordering.
    pub order: [usize; 4],
}

impl RunSpec {
    pub fn trajectories(&self) -> Vec<Trajectory> {
        self.trajectories
            .iter()
            .filter_map(|t| Trajectory::parse(t))
            .collect()
    }
}

/// FNV-1a, 64 bit: stable across platforms and Rust versions (unlike `DefaultHasher`).
fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn slug(s: &str) -> String {
    let mut out: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    out.truncate(40);
    out
}

/// The id of a run. Everything that changes what the run computes enters the hash: the
/// pipeline file as named in the sweep file and what it sets (its settings text, with
/// everything it extends, so a changed file or parent makes new runs instead of reusing
/// stale ones), the overrides, the dataset's input, ground truth and slice, and the seed.
/// The label and dataset name are only the readable part. The plugins' code is not in it:
/// a rebuilt plugin that computes something else needs a new output directory.
pub fn run_id(
    label: &str,
    pipeline_file: &str,
    pipeline_settings: &str,
    overrides: &[String],
    dataset_name: &str,
    dataset_key: &str,
    seed: u64,
) -> String {
    let key = format!(
        "pipeline={pipeline_file}\nsettings={pipeline_settings}\noverrides={}\ndataset={dataset_key}\nseed={seed}\n",
        overrides.join("\u{1f}")
    );
    format!(
        "{}--{}--s{seed}--{:016x}",
        slug(label),
        slug(dataset_name),
        fnv1a(key.as_bytes())
    )
}

/// Every run of a sweep, in axis order (pipeline, dataset, parameter combination, seed),
/// with every swept parameter applied to every pipeline.
pub fn plan(sweep: &Sweep) -> Vec<RunSpec> {
    plan_with(sweep, |_, _| true)
}

/// The cross product of every swept parameter's values, in the sweep file's order.
fn grid(sweep: &Sweep) -> Vec<Vec<(String, String)>> {
    let mut grid: Vec<Vec<(String, String)>> = vec![Vec::new()];
    for axis in &sweep.params {
        grid = grid
            .into_iter()
            .flat_map(|combo| {
                axis.values.iter().map(move |v| {
                    let mut c = combo.clone();
                    c.push((axis.key.clone(), v.clone()));
                    c
                })
            })
            .collect();
    }
    grid
}

/// A pipeline's own parameter combinations: the grid restricted to the parameters that
/// apply to it, each with the position of its first occurrence in the whole grid (so runs
/// order the same whatever applies). A pipeline to which nothing applies has one, empty.
fn pipeline_grid(
    grid: &[Vec<(String, String)>],
    applies: impl Fn(&str) -> bool,
) -> Vec<(usize, Vec<(String, String)>)> {
    let mut out: Vec<(usize, Vec<(String, String)>)> = Vec::new();
    for (gi, combo) in grid.iter().enumerate() {
        let own: Vec<(String, String)> =
            combo.iter().filter(|(k, _)| applies(k)).cloned().collect();
        if !out.iter().any(|(_, c)| c == &own) {
            out.push((gi, own));
        }
    }
    out
}

/// Every run of a sweep, in axis order, with each swept parameter applied only to the
/// pipelines for which `applies(pipeline, "stage.key")` holds: a parameter a pipeline does
/// not have would only repeat the same run. Runs to which every parameter applies keep the
/// ids [`plan`] gives them.
pub fn plan_with(sweep: &Sweep, applies: impl Fn(&PipelineAxis, &str) -> bool) -> Vec<RunSpec> {
    let grid = grid(sweep);
    let mut runs = Vec::new();
    for (pi, p) in sweep.pipelines.iter().enumerate() {
        let own = pipeline_grid(&grid, |k| applies(p, k));
        for (di, d) in sweep.datasets.iter().enumerate() {
            let dataset_key = &d.key;
            for (gi, combo) in &own {
                let mut overrides = p.set.clone();
                overrides.extend(combo.iter().map(|(k, v)| format!("{k}={v}")));
                for (si, &seed) in p.seeds.iter().enumerate() {
                    runs.push(RunSpec {
                        id: run_id(
                            &p.label,
                            &p.file_spec,
                            &p.settings,
                            &overrides,
                            &d.name,
                            dataset_key,
                            seed,
                        ),
                        pipeline: p.label.clone(),
                        pipeline_file: p.file.display().to_string(),
                        dataset: d.name.clone(),
                        input: d.input.clone(),
                        relations: d.relations.as_ref().map(|p| p.display().to_string()),
                        ground_truth: d.ground_truth.as_ref().map(|p| p.display().to_string()),
                        max_scans: d.max_scans,
                        odometry_direction_from_twist: d.odometry_direction_from_twist,
                        acquisition_order: d.acquisition_order,
                        carmen_beam_angles: d.carmen_beam_angles,
                        scan_delay: d.scan_delay,
                        faults: d.faults.as_ref().map(|p| p.display().to_string()),
                        baseline: d.baseline.clone(),
                        params: combo.clone(),
                        overrides: overrides.clone(),
                        seed,
                        trajectories: p.trajectories.iter().map(|t| t.name().to_owned()).collect(),
                        order: [pi, di, *gi, si],
                    });
                }
            }
        }
    }
    runs
}

/// A swept parameter that applies to none of the sweep's pipelines is a mistake (a typo,
/// or a stage none of them has): the error names the sweep file and the parameter's line.
pub fn check_applicable(
    sweep: &Sweep,
    applies: impl Fn(&PipelineAxis, &str) -> bool,
) -> Result<(), String> {
    for axis in &sweep.params {
        if !sweep.pipelines.iter().any(|p| applies(p, &axis.key)) {
            let labels: Vec<&str> = sweep.pipelines.iter().map(|p| p.label.as_str()).collect();
            return Err(format!(
                "{}:{}: parameter `{}` applies to no pipeline of the sweep ({}): none of their plugins declares it",
                sweep.file.display(),
                axis.at,
                axis.key,
                labels.join(", ")
            ));
        }
    }
    Ok(())
}

/// `K/N` with 1 ≤ K ≤ N.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Shard, String> {
        let bad = || format!("--shard {s}: expected K/N with 1 <= K <= N, e.g. 1/4");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = k.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index == 0 || index > count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl Shard {
    /// Whether the run at `position` of the plan belongs to this shard. Runs are dealt out
    /// round-robin in plan order, so shards differ in size by at most one run and each gets
    /// a mix of pipelines and datasets (similar run times).
    pub fn contains(&self, position: usize) -> bool {
        position % self.count == self.index - 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_depend_on_content_only() {
        let id = |settings: &str, set: &str, key: &str, seed: u64| {
            run_id(
                "tinySLAM",
                "../t.toml",
                settings,
                &[set.into()],
                "office",
                key,
                seed,
            )
        };
        let a = id("s", "a.b=1", "k", 3);
        assert_eq!(a, id("s", "a.b=1", "k", 3));
        for other in [
            id("s2", "a.b=1", "k", 3),
            id("s", "a.b=2", "k", 3),
            id("s", "a.b=1", "k2", 3),
            id("s", "a.b=1", "k", 4),
        ] {
            assert_ne!(a, other);
        }
        assert!(a.starts_with("tinySLAM--office--s3--"));
    }

    /// Pipelines `A` (has both swept keys), `odometry` (neither) and `half` (only
    /// `scan_matcher.sigma_xy`), 2 seeds, one dataset.
    fn three_pipelines() -> (tempfile::TempDir, Sweep) {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("p.toml"), "").unwrap();
        let text = "seeds = [1, 2]\n\
            [[pipeline]]\nfile = \"p.toml\"\nlabel = \"A\"\n\
            [[pipeline]]\nfile = \"p.toml\"\nlabel = \"odometry\"\nset = [\"tracker.min_travel=0.1\"]\n\
            [[pipeline]]\nfile = \"p.toml\"\nlabel = \"half\"\n\
            [[dataset]]\ninput = \"sim:office\"\nmax_scans = 10\n\
            [params]\n\"scan_matcher.sigma_xy\" = [0.05, 0.1]\n\"cell_model.span\" = [1, 3]\n";
        let s = crate::spec::parse_sweep(&dir.path().join("s.toml"), text).unwrap();
        (dir, s)
    }

    fn fake_schema(p: &PipelineAxis, key: &str) -> bool {
        match p.label.as_str() {
            "A" => true,
            "half" => key == "scan_matcher.sigma_xy",
            _ => false,
        }
    }

    #[test]
    fn parameters_apply_only_to_the_pipelines_that_have_them() {
        let (_dir, s) = three_pipelines();
        let runs = plan_with(&s, fake_schema);
        let of = |label: &str| -> Vec<&RunSpec> {
            runs.iter().filter(|r| r.pipeline == label).collect()
        };
        // A: 2 × 2 combinations × 2 seeds; odometry: once per seed; half: 2 values × 2 seeds.
        assert_eq!(
            (of("A").len(), of("odometry").len(), of("half").len()),
            (8, 2, 4)
        );
        // No run is planned twice.
        let mut ids: Vec<&str> = runs.iter().map(|r| r.id.as_str()).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), runs.len());
        for r in of("odometry") {
            assert!(r.params.is_empty(), "{:?}", r.params);
            assert_eq!(r.overrides, vec!["tracker.min_travel=0.1".to_owned()]);
        }
        for r in of("half") {
            assert_eq!(r.params.len(), 1);
            assert_eq!(r.params[0].0, "scan_matcher.sigma_xy");
            assert_eq!(
                r.overrides,
                vec![format!("scan_matcher.sigma_xy={}", r.params[0].1)]
            );
        }
        // Runs every parameter applies to keep the ids and order of the full grid.
        let full = plan(&s);
        let a: Vec<(&str, [usize; 4])> = of("A").iter().map(|r| (r.id.as_str(), r.order)).collect();
        let full_a: Vec<(&str, [usize; 4])> = full
            .iter()
            .filter(|r| r.pipeline == "A")
            .map(|r| (r.id.as_str(), r.order))
            .collect();
        assert_eq!(a, full_a);
        // The same sweep plans the same runs.
        assert_eq!(plan_with(&s, fake_schema), runs);
        // A parameter no pipeline has is the sweep file's error, at its line.
        assert!(check_applicable(&s, fake_schema).is_ok());
        let e = check_applicable(&s, |p, k| fake_schema(p, k) && p.label != "A").unwrap_err();
        assert!(
            e.contains("s.toml:17:1:") && e.contains("`cell_model.span`") && !e.contains('\n'),
            "{e}"
        );
    }

    #[test]
    fn shards_partition_the_plan() {
        let n = 3;
        let shards: Vec<Shard> = (1..=n)
            .map(|k| format!("{k}/{n}").parse().unwrap())
            .collect();
        for pos in 0..10 {
            assert_eq!(shards.iter().filter(|s| s.contains(pos)).count(), 1);
        }
        assert!("0/2".parse::<Shard>().is_err());
        assert!("3/2".parse::<Shard>().is_err());
        assert!("x".parse::<Shard>().is_err());
    }
}
