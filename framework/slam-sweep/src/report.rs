//! Merging stored results and writing `results.csv` and `report.md`.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::plan::RunSpec;
use crate::record::{METRICS, RunRecord, Status, Stored};

/// The results of one or more output directories, merged by run id.
pub struct Merged {
    pub name: String,
    /// Swept parameter keys, in order.
    pub params: Vec<String>,
    /// Every planned run (union of the plans), in plan order.
    pub planned: Vec<RunSpec>,
    /// Finished runs and the directory holding each, in plan order.
    pub records: Vec<(RunRecord, PathBuf)>,
    /// Runs started and not finished in any directory.
    pub running: Vec<String>,
}

/// Run counts for progress lines and the report header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Counts {
    pub planned: usize,
    pub ok: usize,
    pub failed: usize,
    pub running: usize,
    pub pending: usize,
}

impl std::fmt::Display for Counts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} runs: {} done ({} ok, {} failed), {} running or interrupted, {} not started",
            self.planned,
            self.ok + self.failed,
            self.ok,
            self.failed,
            self.running,
            self.pending
        )
    }
}

fn sort_key(r: &RunSpec) -> ([usize; 4], String) {
    (r.order, r.id.clone())
}

/// Merges stored directories. A run stored in several directories is taken once: a
/// successful record wins over a failed one, then the first directory given.
pub fn merge(stored: &[Stored]) -> Merged {
    let mut name = String::new();
    let mut params: Vec<String> = Vec::new();
    let mut planned: BTreeMap<String, RunSpec> = BTreeMap::new();
    let mut records: BTreeMap<String, (RunRecord, PathBuf)> = BTreeMap::new();
    let mut started: BTreeSet<String> = BTreeSet::new();
    for s in stored {
        if let Some(p) = &s.plan {
            if name.is_empty() {
                name = p.name.clone();
            }
            for k in &p.params {
                if !params.contains(k) {
                    params.push(k.clone());
                }
            }
            for r in &p.runs {
                planned.entry(r.id.clone()).or_insert_with(|| r.clone());
            }
        }
        for r in &s.records {
            let dir = crate::record::run_dir(&s.dir, &r.run.id);
            let replace = match records.get(&r.run.id) {
                None => true,
                Some((old, _)) => old.status == Status::Failed && r.status == Status::Ok,
            };
            if replace {
                records.insert(r.run.id.clone(), (r.clone(), dir));
            }
            planned
                .entry(r.run.id.clone())
                .or_insert_with(|| r.run.clone());
            for (k, _) in &r.run.params {
                if !params.contains(k) {
                    params.push(k.clone());
                }
            }
        }
        started.extend(s.started.iter().cloned());
    }
    let running: Vec<String> = started
        .into_iter()
        .filter(|id| !records.contains_key(id))
        .collect();
    let mut planned: Vec<RunSpec> = planned.into_values().collect();
    planned.sort_by_key(sort_key);
    let mut records: Vec<(RunRecord, PathBuf)> = records.into_values().collect();
    records.sort_by_key(|(r, _)| sort_key(&r.run));
    Merged {
        name,
        params,
        planned,
        records,
        running,
    }
}

impl Merged {
    pub fn counts(&self) -> Counts {
        let ok = self
            .records
            .iter()
            .filter(|(r, _)| r.status == Status::Ok)
            .count();
        let failed = self.records.len() - ok;
        let running = self.running.len();
        Counts {
            planned: self.planned.len(),
            ok,
            failed,
            running,
            pending: self.planned.len().saturating_sub(ok + failed + running),
        }
    }

    /// Whether the pipeline is evaluated on more than one trajectory (then columns name it).
    fn multi_trajectory(&self, pipeline: &str) -> bool {
        self.planned
            .iter()
            .any(|r| r.pipeline == pipeline && r.trajectories.len() > 1)
    }

    fn combos(&self) -> Vec<Vec<(String, String)>> {
        let mut out: Vec<Vec<(String, String)>> = Vec::new();
        for r in &self.planned {
            if !out.contains(&r.params) {
                out.push(r.params.clone());
            }
        }
        out
    }

    fn params_suffix(&self, run: &RunSpec) -> String {
        if self.combos().len() > 1 && !run.params.is_empty() {
            let p: Vec<String> = run.params.iter().map(|(k, v)| format!("{k}={v}")).collect();
            format!(" [{}]", p.join(", "))
        } else {
            String::new()
        }
    }

    /// The column of a run's trajectory in comparison tables: the pipeline's label, its
    /// trajectory when it has two, and the parameter values when several are swept.
    pub fn column(&self, run: &RunSpec, trajectory: &str) -> String {
        let mut c = run.pipeline.clone();
        if self.multi_trajectory(&run.pipeline) {
            c = format!("{c} {trajectory}");
        }
        c + &self.params_suffix(run)
    }

    /// The column of a run where trajectories do not matter (time per scan).
    pub fn run_column(&self, run: &RunSpec) -> String {
        run.pipeline.clone() + &self.params_suffix(run)
    }

    /// Columns in plan order.
    pub fn columns(&self) -> Vec<String> {
        let mut cols: Vec<String> = Vec::new();
        for r in &self.planned {
            for t in &r.trajectories {
                let c = self.column(r, t);
                if !cols.contains(&c) {
                    cols.push(c);
                }
            }
        }
        cols
    }

    /// Datasets in plan order.
    pub fn datasets(&self) -> Vec<String> {
        let mut ds: Vec<String> = Vec::new();
        for r in &self.planned {
            if !ds.contains(&r.dataset) {
                ds.push(r.dataset.clone());
            }
        }
        ds
    }

    /// Values of `metric` for each (dataset, column), over seeds, plus the planned count.
    pub fn cells(&self, metric: &str) -> BTreeMap<(String, String), (Vec<f64>, usize)> {
        let mut out: BTreeMap<(String, String), (Vec<f64>, usize)> = BTreeMap::new();
        for r in &self.planned {
            for t in &r.trajectories {
                out.entry((r.dataset.clone(), self.column(r, t)))
                    .or_default()
                    .1 += 1;
            }
        }
        for (rec, _) in &self.records {
            for tr in &rec.results {
                if let Some(v) = tr.metrics.get(metric)
                    && v.is_finite()
                {
                    out.entry((
                        rec.run.dataset.clone(),
                        self.column(&rec.run, &tr.trajectory),
                    ))
                    .or_default()
                    .0
                    .push(*v);
                }
            }
        }
        out
    }

    /// Metrics that at least one run has.
    pub fn present_metrics(&self) -> Vec<&'static crate::record::MetricInfo> {
        METRICS
            .iter()
            .filter(|m| {
                self.records
                    .iter()
                    .any(|(r, _)| r.results.iter().any(|t| t.metrics.contains_key(m.key)))
            })
            .collect()
    }
}

/// Mean and sample standard deviation (n − 1; 0 for a single value).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

fn opt<T: ToString>(v: Option<T>) -> String {
    v.map(|x| x.to_string()).unwrap_or_default()
}

/// Columns of results.csv that measure the machine rather than the algorithm.
pub const RESOURCE_COLUMNS: &[&str] = &[
    "wall_seconds",
    "run_seconds",
    "seconds_per_scan",
    "peak_memory_mib",
];

/// `results.csv`: one row per run and evaluated trajectory, with every axis value, every
/// metric, and the run's resource use. Failed runs have their error and no metrics.
pub fn results_csv(m: &Merged) -> String {
    let mut header: Vec<String> = [
        "run_id",
        "pipeline",
        "trajectory",
        "dataset",
        "input",
        "max_scans",
        "seed",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    header.extend(m.params.iter().cloned());
    header.push("status".into());
    header.push("error".into());
    header.extend(METRICS.iter().map(|x| x.key.to_string()));
    header.push("scans".into());
    header.extend(RESOURCE_COLUMNS.iter().map(|s| s.to_string()));
    let mut out = header.join(",") + "\n";
    for (rec, _) in &m.records {
        let r = &rec.run;
        let trajs: Vec<String> = if rec.results.is_empty() {
            r.trajectories.clone()
        } else {
            rec.results.iter().map(|t| t.trajectory.clone()).collect()
        };
        for t in trajs {
            let res = rec.results.iter().find(|x| x.trajectory == t);
            let mut row: Vec<String> = vec![
                r.id.clone(),
                r.pipeline.clone(),
                t.clone(),
                r.dataset.clone(),
                r.input.clone(),
                opt(r.max_scans),
                r.seed.to_string(),
            ];
            for k in &m.params {
                row.push(
                    r.params
                        .iter()
                        .find(|(pk, _)| pk == k)
                        .map(|(_, v)| v.clone())
                        .unwrap_or_default(),
                );
            }
            let status = match (rec.status, res.and_then(|x| x.error.as_ref())) {
                (Status::Failed, _) => "failed",
                (Status::Ok, Some(_)) => "eval_failed",
                (Status::Ok, None) => "ok",
            };
            row.push(status.into());
            row.push(
                rec.error
                    .clone()
                    .or_else(|| res.and_then(|x| x.error.clone()))
                    .unwrap_or_default(),
            );
            for metric in METRICS {
                row.push(opt(res.and_then(|x| x.metrics.get(metric.key))));
            }
            row.push(opt(rec.scans));
            row.push(format!("{:.3}", rec.wall_seconds));
            row.push(opt(rec.run_seconds.map(|x| format!("{x:.3}"))));
            row.push(opt(rec.seconds_per_scan.map(|x| format!("{x:.6}"))));
            row.push(opt(rec.peak_memory_mib.map(|x| format!("{x:.1}"))));
            let row: Vec<String> = row.iter().map(|s| csv_field(s)).collect();
            out += &row.join(",");
            out.push('\n');
        }
    }
    out
}

fn cell_text(values: &[f64], planned: usize) -> String {
    if values.is_empty() {
        return "–".into();
    }
    let (mean, std) = mean_std(values);
    // One value (a pipeline with one seed, or one run finished) has no spread to show.
    let mut s = if values.len() == 1 {
        format!("{mean:.3}")
    } else {
        format!("{mean:.3} ± {std:.3}")
    };
    if values.len() < planned {
        s += &format!(" ({}/{planned})", values.len());
    }
    s
}

/// The length of a dataset's row: the ground truth's when there is one, else the mean
/// length of the estimated trajectories (marked `≈`).
fn dataset_length(m: &Merged, dataset: &str) -> String {
    let mut gt = Vec::new();
    let mut est = Vec::new();
    for (rec, _) in &m.records {
        if rec.run.dataset != dataset {
            continue;
        }
        for t in &rec.results {
            if let Some(v) = t.metrics.get("gt_length") {
                gt.push(*v);
            }
            if t.trajectory == "offline"
                && let Some(v) = t.metrics.get("length")
            {
                est.push(*v);
            }
        }
    }
    if !gt.is_empty() {
        format!("{:.0}", mean_std(&gt).0)
    } else if !est.is_empty() {
        format!("≈{:.0}", mean_std(&est).0)
    } else {
        "–".into()
    }
}

fn dataset_label(m: &Merged, dataset: &str) -> String {
    let Some(r) = m.planned.iter().find(|r| r.dataset == dataset) else {
        return dataset.to_owned();
    };
    match r.max_scans {
        Some(n) => format!("{dataset} (first {n} scans)"),
        None => dataset.to_owned(),
    }
}

fn table_row(cells: &[String]) -> String {
    format!("| {} |\n", cells.join(" | "))
}

/// Whether a cell of a report table holds a value (not `–`: no run has one; not empty: not
/// planned).
fn has_value(cell: &str) -> bool {
    !cell.is_empty() && cell != "–"
}

/// A table of report.md whose first `labels` columns name the row and the others hold
/// values. Rendered without the value columns and rows that have no value in any cell (a
/// metric a dataset has no ground truth for, a pipeline a parameter does not apply to):
/// `None` when nothing is left.
struct Table {
    header: Vec<String>,
    labels: usize,
    rows: Vec<Vec<String>>,
}

impl Table {
    fn render(&self) -> Option<String> {
        let rows: Vec<&Vec<String>> = self
            .rows
            .iter()
            .filter(|r| r[self.labels..].iter().any(|c| has_value(c)))
            .collect();
        let keep: Vec<usize> = (0..self.header.len())
            .filter(|&i| i < self.labels || rows.iter().any(|r| has_value(&r[i])))
            .collect();
        if rows.is_empty() || keep.len() == self.labels {
            return None;
        }
        let pick = |r: &[String]| keep.iter().map(|&i| r[i].clone()).collect::<Vec<_>>();
        let mut s = table_row(&pick(&self.header));
        s += &table_row(&vec!["---".to_owned(); keep.len()]);
        for r in rows {
            s += &table_row(&pick(r));
        }
        s.push('\n');
        Some(s)
    }
}

/// `report.md`: status, one comparison table per metric (rows: datasets with their
/// length; columns: pipelines; cells: mean ± std over seeds, as in Filatov et al.), with
/// two or more swept parameters one ablation table per parameter and metric, time per scan,
/// and the failed runs. Tables leave out rows and columns without any value.
pub fn report_md(m: &Merged, plots: &[String]) -> String {
    let mut s = String::new();
    let title = if m.name.is_empty() { "Sweep" } else { &m.name };
    let _ = writeln!(s, "# {title}\n");
    let counts = m.counts();
    let _ = writeln!(s, "{counts}.\n");
    if counts.running + counts.pending > 0 {
        let _ = writeln!(
            s,
            "This report is partial: it covers the runs finished so far.\n"
        );
    }
    let _ = writeln!(
        s,
        "Cells: mean ± sample standard deviation over seeds; a cell without `±` is a \
         single run (a pipeline given one seed, or `(1/n)`: one run finished); `(k/n)`: only k of n runs have the \
         value (the others failed or are not finished); `–`: none. Lengths are in metres; `≈` \
         marks the mean length of the estimated trajectories where there is no ground-truth \
         trajectory. Rows and columns without any value are left out (failed runs are listed \
         at the end).\n"
    );
    if let [key] = m.params.as_slice() {
        let _ = writeln!(
            s,
            "One parameter is swept: the comparison tables have a column per value of `{key}` \
             (pipelines it does not apply to have one column).\n"
        );
    }
    let columns = m.columns();
    let datasets = m.datasets();
    for metric in m.present_metrics() {
        if metric.key == "length" || metric.key == "gt_length" {
            continue;
        }
        let cells = m.cells(metric.key);
        let mut header = vec!["sequence".to_owned(), "length, m".to_owned()];
        header.extend(columns.iter().cloned());
        let mut table = Table {
            header,
            labels: 2,
            rows: Vec::new(),
        };
        for d in &datasets {
            let mut row = vec![dataset_label(m, d), dataset_length(m, d)];
            for c in &columns {
                let (v, n) = cells
                    .get(&(d.clone(), c.clone()))
                    .cloned()
                    .unwrap_or_default();
                row.push(if n == 0 {
                    String::new()
                } else {
                    cell_text(&v, n)
                });
            }
            table.rows.push(row);
        }
        if let Some(t) = table.render() {
            let _ = writeln!(s, "## {} ({})\n", metric.title, metric.unit);
            s += &t;
        }
    }
    // Ablation tables: one per swept parameter and metric; other parameters are pooled.
    // With one swept parameter the comparison tables have a column per value: an ablation
    // table would repeat them, transposed.
    let ablated: &[String] = if m.params.len() > 1 { &m.params } else { &[] };
    for key in ablated {
        let mut values: Vec<String> = Vec::new();
        for r in &m.planned {
            if let Some((_, v)) = r.params.iter().find(|(k, _)| k == key)
                && !values.contains(v)
            {
                values.push(v.clone());
            }
        }
        let mut groups: Vec<(String, String, String)> = Vec::new(); // pipeline, trajectory, dataset
        for r in &m.planned {
            for t in &r.trajectories {
                let g = (r.pipeline.clone(), t.clone(), r.dataset.clone());
                if !groups.contains(&g) {
                    groups.push(g);
                }
            }
        }
        for metric in m.present_metrics() {
            if metric.key == "length" || metric.key == "gt_length" {
                continue;
            }
            let mut header = vec![format!("`{key}`")];
            for (p, t, d) in &groups {
                let label = if m.multi_trajectory(p) {
                    format!("{p} {t}, {d}")
                } else {
                    format!("{p}, {d}")
                };
                header.push(label);
            }
            let mut table = Table {
                header,
                labels: 1,
                rows: Vec::new(),
            };
            for v in &values {
                let mut row = vec![v.clone()];
                for (p, t, d) in &groups {
                    let matches = |r: &RunSpec| {
                        &r.pipeline == p
                            && &r.dataset == d
                            && r.params.iter().any(|(k, x)| k == key && x == v)
                    };
                    let planned = m
                        .planned
                        .iter()
                        .filter(|r| matches(r) && r.trajectories.contains(t))
                        .count();
                    let vals: Vec<f64> = m
                        .records
                        .iter()
                        .filter(|(r, _)| matches(&r.run))
                        .filter_map(|(r, _)| {
                            r.results
                                .iter()
                                .find(|x| &x.trajectory == t)
                                .and_then(|x| x.metrics.get(metric.key))
                                .copied()
                        })
                        .filter(|x| x.is_finite())
                        .collect();
                    row.push(if planned == 0 {
                        String::new()
                    } else {
                        cell_text(&vals, planned)
                    });
                }
                table.rows.push(row);
            }
            if let Some(t) = table.render() {
                let _ = writeln!(
                    s,
                    "## Ablation of `{key}`: {} ({})\n",
                    metric.title, metric.unit
                );
                let _ = writeln!(s, "Pooled over the other swept parameters.\n");
                s += &t;
            }
        }
    }
    s += &fault_ratios_md(&fault_ratios(m));
    // Time per scan: a property of the run, so one column per pipeline (and parameters).
    let mut tcols: Vec<String> = Vec::new();
    for r in &m.planned {
        let c = m.run_column(r);
        if !tcols.contains(&c) {
            tcols.push(c);
        }
    }
    let mut header = vec!["sequence".to_owned()];
    header.extend(tcols.iter().cloned());
    let mut table = Table {
        header,
        labels: 1,
        rows: Vec::new(),
    };
    for d in &datasets {
        let mut row = vec![dataset_label(m, d)];
        for c in &tcols {
            let planned = m
                .planned
                .iter()
                .filter(|r| &r.dataset == d && &m.run_column(r) == c)
                .count();
            let vals: Vec<f64> = m
                .records
                .iter()
                .filter(|(r, _)| &r.run.dataset == d && &m.run_column(&r.run) == c)
                .filter_map(|(r, _)| r.seconds_per_scan.map(|x| x * 1e3))
                .collect();
            row.push(if planned == 0 {
                String::new()
            } else {
                cell_text(&vals, planned)
            });
        }
        table.rows.push(row);
    }
    if let Some(t) = table.render() {
        let _ = writeln!(s, "## Time per processed scan (ms)\n");
        s += &t;
    }
    let failed: Vec<&RunRecord> = m
        .records
        .iter()
        .map(|(r, _)| r)
        .filter(|r| r.status == Status::Failed)
        .collect();
    // Each pipeline's warnings once (every run of a pipeline resolves it the same way, up to
    // the swept keys).
    let mut warnings: BTreeMap<(&str, &str), usize> = BTreeMap::new();
    for (r, _) in &m.records {
        for w in &r.pipeline_warnings {
            *warnings
                .entry((r.run.pipeline.as_str(), w.as_str()))
                .or_default() += 1;
        }
    }
    if !warnings.is_empty() {
        let _ = writeln!(s, "## Pipeline warnings\n");
        s += &table_row(&["pipeline".into(), "warning".into(), "runs".into()]);
        s += &table_row(&["---".into(), "---".into(), "---".into()]);
        for ((pipeline, w), n) in warnings {
            s += &table_row(&[pipeline.into(), w.replace('|', "\\|"), n.to_string()]);
        }
        s.push('\n');
    }
    if !failed.is_empty() {
        let _ = writeln!(s, "## Failed runs\n");
        s += &table_row(&["run".into(), "error".into()]);
        s += &table_row(&["---".into(), "---".into()]);
        for r in failed {
            let e = r.error.clone().unwrap_or_default().replace('|', "\\|");
            s += &table_row(&[format!("`{}`", r.run.id), e]);
        }
        s.push('\n');
    }
    if !plots.is_empty() {
        let _ = writeln!(s, "## Plots\n");
        for p in plots {
            if p.ends_with(".png") {
                let _ = writeln!(s, "![{p}]({p})\n");
            }
        }
    }
    s
}

/// Writes `results.csv`, `report.md` and the plots into `out`; returns the plot files.
pub fn write_report(m: &Merged, out: &Path) -> Result<Vec<String>, String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let plots = crate::plots::write_plots(m, &out.join("plots"))?;
    let plots: Vec<String> = plots.into_iter().map(|p| format!("plots/{p}")).collect();
    let w = |name: &str, text: &str| {
        let p = out.join(name);
        slam_io::atomic_write(&p, text.as_bytes()).map_err(|e| format!("{}: {e}", p.display()))
    };
    w("results.csv", &results_csv(m))?;
    w("report.md", &report_md(m, &plots))?;
    let ratios = fault_ratios(m);
    if !ratios.is_empty() {
        w("fault_ratios.csv", &fault_ratios_csv(&ratios))?;
    }
    Ok(plots)
}

/// The fault target: a faulty dataset's mean error may be this many times its clean
/// baseline's ...
pub const FAULT_RATIO_LIMIT: f64 = 1.5;
/// ... or this much more (metres), whichever allows more, so that a pipeline whose clean
/// error is tiny is not failed for centimetres.
pub const FAULT_ABSOLUTE_SLACK: f64 = 0.02;

/// A faulty dataset against its clean baseline, for one pipeline column.
#[derive(Clone, Debug, PartialEq)]
pub struct FaultRatio {
    /// The pipeline column (as in the comparison tables).
    pub column: String,
    pub dataset: String,
    pub baseline: String,
    /// The error compared: ATE RMSE where there is ground truth, else the Freiburg
    /// relations metric's mean translation error.
    pub metric: &'static str,
    /// Mean over seeds, runs with a value, runs planned.
    pub faulty: Option<(f64, usize, usize)>,
    pub clean: Option<(f64, usize, usize)>,
}

impl FaultRatio {
    pub fn ratio(&self) -> Option<f64> {
        match (self.faulty, self.clean) {
            (Some((f, ..)), Some((c, ..))) if c > 0.0 => Some(f / c),
            _ => None,
        }
    }

    /// The largest error that passes: max(1.5 × clean, clean + 0.02 m).
    pub fn limit(&self) -> Option<f64> {
        self.clean
            .map(|(c, ..)| (FAULT_RATIO_LIMIT * c).max(c + FAULT_ABSOLUTE_SLACK))
    }

    pub fn pass(&self) -> Option<bool> {
        Some(self.faulty?.0 <= self.limit()?)
    }
}

/// Every (pipeline column, dataset with a `baseline`) pair of the sweep, in plan order.
pub fn fault_ratios(m: &Merged) -> Vec<FaultRatio> {
    let mut out: Vec<FaultRatio> = Vec::new();
    let ate = m.cells("ate_rmse");
    let rel = m.cells("rel_freiburg_trans");
    let summary = |cells: &BTreeMap<(String, String), (Vec<f64>, usize)>, d: &str, c: &str| {
        cells
            .get(&(d.to_owned(), c.to_owned()))
            .filter(|(v, _)| !v.is_empty())
            .map(|(v, n)| (mean_std(v).0, v.len(), *n))
    };
    for r in &m.planned {
        let Some(baseline) = &r.baseline else {
            continue;
        };
        for t in &r.trajectories {
            let column = m.column(r, t);
            if out
                .iter()
                .any(|x| x.column == column && x.dataset == r.dataset)
            {
                continue;
            }
            // Ground truth when the runs have it (the simulator), else relations.
            let has_ate = summary(&ate, &r.dataset, &column).is_some()
                || summary(&ate, baseline, &column).is_some();
            let (metric, cells) = if has_ate || r.relations.is_none() {
                ("ate_rmse", &ate)
            } else {
                ("rel_freiburg_trans", &rel)
            };
            out.push(FaultRatio {
                faulty: summary(cells, &r.dataset, &column),
                clean: summary(cells, baseline, &column),
                column,
                dataset: r.dataset.clone(),
                baseline: baseline.clone(),
                metric,
            });
        }
    }
    out
}

fn mean_text(v: Option<(f64, usize, usize)>) -> String {
    match v {
        None => "–".into(),
        Some((mean, k, n)) if k < n => format!("{mean:.3} ({k}/{n})"),
        Some((mean, ..)) => format!("{mean:.3}"),
    }
}

/// The report's fault-ratio section (empty without datasets naming a `baseline`).
pub fn fault_ratios_md(rows: &[FaultRatio]) -> String {
    if rows.is_empty() {
        return String::new();
    }
    let mut s = String::from("## Faults against their clean baseline\n\n");
    let passed = rows.iter().filter(|r| r.pass() == Some(true)).count();
    let judged = rows.iter().filter(|r| r.pass().is_some()).count();
    let _ = writeln!(
        s,
        "Mean error over seeds with the fault and on the clean `baseline` dataset; target: \
         within {FAULT_RATIO_LIMIT}× of clean or +{FAULT_ABSOLUTE_SLACK} m, whichever is larger \
         (`limit`). {passed} of {judged} pass. Also in fault_ratios.csv.\n"
    );
    s += &table_row(
        &[
            "pipeline",
            "dataset",
            "baseline",
            "metric",
            "with fault, m",
            "clean, m",
            "ratio",
            "limit, m",
            "pass",
        ]
        .map(String::from),
    );
    s += &table_row(&vec!["---".to_owned(); 9]);
    for r in rows {
        s += &table_row(&[
            r.column.clone(),
            r.dataset.clone(),
            r.baseline.clone(),
            r.metric.to_owned(),
            mean_text(r.faulty),
            mean_text(r.clean),
            opt(r.ratio().map(|x| format!("{x:.2}"))),
            opt(r.limit().map(|x| format!("{x:.3}"))),
            match r.pass() {
                Some(true) => "yes".into(),
                Some(false) => "**no**".into(),
                None => "–".into(),
            },
        ]);
    }
    s.push('\n');
    s
}

/// `fault_ratios.csv`: the fault-ratio table, one row per pipeline column and faulty dataset.
pub fn fault_ratios_csv(rows: &[FaultRatio]) -> String {
    let mut out = String::from(
        "pipeline,dataset,baseline,metric,faulty_mean,faulty_runs,baseline_mean,baseline_runs,ratio,limit,pass\n",
    );
    for r in rows {
        let (fm, fk) = (opt(r.faulty.map(|x| x.0)), opt(r.faulty.map(|x| x.1)));
        let (cm, ck) = (opt(r.clean.map(|x| x.0)), opt(r.clean.map(|x| x.1)));
        let row = [
            r.column.clone(),
            r.dataset.clone(),
            r.baseline.clone(),
            r.metric.to_owned(),
            fm,
            fk,
            cm,
            ck,
            opt(r.ratio()),
            opt(r.limit()),
            opt(r.pass()),
        ];
        out += &row
            .iter()
            .map(|f| csv_field(f))
            .collect::<Vec<_>>()
            .join(",");
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::cell_text;

    #[test]
    fn cells_show_a_spread_only_for_several_values() {
        assert_eq!(cell_text(&[0.1, 0.3], 2), "0.200 ± 0.141");
        assert_eq!(cell_text(&[0.25], 1), "0.250");
        assert_eq!(cell_text(&[0.25], 5), "0.250 (1/5)");
        assert_eq!(cell_text(&[0.1, 0.3], 5), "0.200 ± 0.141 (2/5)");
        assert_eq!(cell_text(&[], 5), "–");
    }
}

#[cfg(test)]
mod fault_ratio_tests {
    use super::*;

    /// Pipelines A and B on a clean dataset and two faulty ones comparing with it, 2 seeds;
    /// `ate[pipeline][dataset]` the ATE of each finished seed.
    fn merged(ate: &[(&str, &str, &[f64])]) -> Merged {
        let spec = |p: &str, d: &str, seed: u64| -> RunSpec {
            let baseline = (d != "office").then_some("office");
            serde_json::from_value(serde_json::json!({
                "id": format!("{p}--{d}--s{seed}"),
                "pipeline": p,
                "pipeline_file": format!("{p}.toml"),
                "dataset": d,
                "input": "sim:office",
                "baseline": baseline,
                "params": [],
                "overrides": [],
                "seed": seed,
                "trajectories": ["offline"],
                "order": [0, 0, 0, seed],
            }))
            .unwrap()
        };
        let mut planned = Vec::new();
        let mut records = Vec::new();
        for (p, d, values) in ate {
            for seed in [1, 2] {
                planned.push(spec(p, d, seed));
            }
            for (i, v) in values.iter().enumerate() {
                let rec: RunRecord = serde_json::from_value(serde_json::json!({
                    "run": spec(p, d, i as u64 + 1),
                    "status": "ok",
                    "results": [{"trajectory": "offline", "metrics": {"ate_rmse": v}}],
                    "wall_seconds": 1.0,
                }))
                .unwrap();
                records.push((rec, PathBuf::from("runs")));
            }
        }
        Merged {
            name: "faults".into(),
            params: Vec::new(),
            planned,
            records,
            running: Vec::new(),
        }
    }

    #[test]
    fn fault_ratios_divide_by_the_baseline_and_judge_against_the_target() {
        let m = merged(&[
            ("A", "office", &[0.10, 0.12]),
            ("A", "stall", &[0.15, 0.17]),
            ("A", "drop", &[0.2, 0.3]),
            ("B", "office", &[0.01, 0.01]),
            ("B", "stall", &[0.028, 0.030]),
            ("B", "drop", &[0.05]),
        ]);
        let rows = fault_ratios(&m);
        let row = |c: &str, d: &str| {
            rows.iter()
                .find(|r| r.column == c && r.dataset == d)
                .unwrap()
        };
        assert_eq!(
            rows.len(),
            4,
            "one row per pipeline and faulty dataset: {rows:?}"
        );
        // A, stall: 0.16 / 0.11 = 1.45, under 1.5×.
        let a = row("A", "stall");
        assert!((a.ratio().unwrap() - 0.16 / 0.11).abs() < 1e-12);
        assert!((a.limit().unwrap() - 0.165).abs() < 1e-12);
        assert_eq!(
            (a.pass(), a.metric, a.baseline.as_str()),
            (Some(true), "ate_rmse", "office")
        );
        // B, stall: 2.9× the clean error, but within the +0.02 m slack.
        let b = row("B", "stall");
        assert!((b.ratio().unwrap() - 2.9).abs() < 1e-9);
        assert!((b.limit().unwrap() - 0.03).abs() < 1e-12);
        assert_eq!(b.pass(), Some(true));
        assert_eq!(row("A", "drop").pass(), Some(false));
        let bd = row("B", "drop");
        assert_eq!((bd.pass(), bd.faulty), (Some(false), Some((0.05, 1, 2))));

        let md = fault_ratios_md(&rows);
        assert!(md.contains("2 of 4 pass"), "{md}");
        assert!(
            md.contains("| A | stall | office | ate_rmse | 0.160 | 0.110 | 1.45 | 0.165 | yes |"),
            "{md}"
        );
        assert!(
            md.contains(
                "| B | drop | office | ate_rmse | 0.050 (1/2) | 0.010 | 5.00 | 0.030 | **no** |"
            ),
            "{md}"
        );
        assert!(report_md(&m, &[]).contains("## Faults against their clean baseline"));
        let csv = fault_ratios_csv(&rows);
        assert_eq!(csv.lines().count(), 5);
        assert!(
            csv.lines()
                .any(|l| l.starts_with("B,drop,office,ate_rmse,0.05,1,0.01,2,5,0.03,false")),
            "{csv}"
        );
        // Without baselines there is no table.
        let mut clean = merged(&[("A", "office", &[0.1])]);
        clean.planned.retain(|r| r.baseline.is_none());
        assert!(fault_ratios(&clean).is_empty());
        assert!(!report_md(&clean, &[]).contains("Faults against"));
    }
}

#[cfg(test)]
mod table_tests {
    use super::*;

    /// A finished (or failed, without `metrics`) run of `pipeline` on `dataset` with the
    /// swept `params`.
    fn record(
        pipeline: &str,
        dataset: &str,
        params: &[(&str, &str)],
        seed: u64,
        metrics: Option<&[(&str, f64)]>,
    ) -> (RunSpec, Option<RunRecord>) {
        let params: Vec<(String, String)> = params
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        let id = format!("{pipeline}--{dataset}--{params:?}--s{seed}");
        let spec: RunSpec = serde_json::from_value(serde_json::json!({
            "id": id,
            "pipeline": pipeline,
            "pipeline_file": format!("{pipeline}.toml"),
            "dataset": dataset,
            "input": "sim:office",
            "params": params,
            "overrides": [],
            "seed": seed,
            "trajectories": ["offline"],
            "order": [0, 0, 0, seed],
        }))
        .unwrap();
        let rec = serde_json::from_value(match metrics {
            Some(m) => serde_json::json!({
                "run": spec,
                "status": "ok",
                "results": [{"trajectory": "offline", "metrics": m.iter().copied().collect::<BTreeMap<&str, f64>>()}],
                "wall_seconds": 1.0,
                "seconds_per_scan": 0.002,
            }),
            None => serde_json::json!({
                "run": spec,
                "status": "failed",
                "error": "boom",
                "results": [],
                "wall_seconds": 1.0,
            }),
        })
        .unwrap();
        (spec, Some(rec))
    }

    fn merged(runs: Vec<(RunSpec, Option<RunRecord>)>, params: &[&str]) -> Merged {
        let (planned, records): (Vec<RunSpec>, Vec<Option<RunRecord>>) = runs.into_iter().unzip();
        Merged {
            name: "t".into(),
            params: params.iter().map(|s| s.to_string()).collect(),
            planned,
            records: records
                .into_iter()
                .flatten()
                .map(|r| (r, PathBuf::from("runs")))
                .collect(),
            running: Vec::new(),
        }
    }

    /// The lines of the section headed `## {title}` (to the next heading).
    fn section<'a>(md: &'a str, title: &str) -> Vec<&'a str> {
        let start = md
            .find(&format!("## {title}\n"))
            .unwrap_or_else(|| panic!("no section {title}:\n{md}"));
        md[start..]
            .lines()
            .skip(1)
            .take_while(|l| !l.starts_with("## "))
            .filter(|l| l.starts_with('|'))
            .collect()
    }

    /// tinySLAM swept over `sigma_xy` (and `span` when `two`), an odometry baseline the
    /// parameters do not apply to, a pipeline whose every run failed; `office` has ground
    /// truth (ATE), `aces` relations.
    fn study(two: bool) -> Merged {
        let sigma = "scan_matcher.sigma_xy";
        let span = "cell_model.span";
        let mut runs = Vec::new();
        for (d, metric) in [("office", "ate_rmse"), ("aces", "rel_freiburg_trans")] {
            for v in ["0.05", "0.1"] {
                let spans: &[&str] = if two { &["1", "3"] } else { &[""] };
                for sp in spans {
                    let mut p = vec![(sigma, v)];
                    if two {
                        p.push((span, *sp));
                    }
                    let x: f64 = v.parse().unwrap();
                    runs.push(record("tinySLAM", d, &p, 1, Some(&[(metric, x)][..])));
                }
            }
            runs.push(record("odometry", d, &[], 1, Some(&[(metric, 1.0)][..])));
            runs.push(record("broken", d, &[], 1, None));
        }
        let params: Vec<&str> = if two { vec![sigma, span] } else { vec![sigma] };
        merged(runs, &params)
    }

    #[test]
    fn tables_leave_out_rows_and_columns_without_values() {
        let md = report_md(&study(false), &[]);
        let ate = section(&md, "ATE RMSE (translation) (m)");
        assert_eq!(
            ate[0],
            "| sequence | length, m | tinySLAM [scan_matcher.sigma_xy=0.05] | tinySLAM [scan_matcher.sigma_xy=0.1] | odometry |",
            "{md}"
        );
        // No ground truth on aces: no aces row; `broken` has no value anywhere: no column.
        assert_eq!(ate.len(), 3, "{md}");
        assert!(
            ate[2].starts_with("| office | – | 0.050 | 0.100 | 1.000 |"),
            "{md}"
        );
        let rel = section(
            &md,
            "Relations metric, Freiburg variant, mean |translation error| (m)",
        );
        assert_eq!(rel.len(), 3, "{md}");
        assert!(rel[2].starts_with("| aces |"), "{md}");
        let time = section(&md, "Time per processed scan (ms)");
        assert!(!time[0].contains("broken"), "{md}");
        assert!(
            md.contains("## Failed runs") && md.contains("`broken--"),
            "{md}"
        );
    }

    /// A pipeline's warnings are listed once, with the number of its runs that had them.
    #[test]
    fn pipeline_warnings_are_listed_once_per_pipeline() {
        let mut m = study(false);
        let w = "particle store with a deterministic tracker: identical hypotheses";
        for (r, _) in m
            .records
            .iter_mut()
            .filter(|(r, _)| r.run.pipeline == "tinySLAM")
        {
            r.pipeline_warnings = vec![w.to_owned()];
        }
        let md = report_md(&m, &[]);
        let rows = section(&md, "Pipeline warnings");
        assert_eq!(rows.len(), 3, "{md}");
        assert_eq!(rows[2], format!("| tinySLAM | {w} | 4 |"), "{md}");
        assert!(!report_md(&study(false), &[]).contains("Pipeline warnings"));
    }

    #[test]
    fn one_swept_parameter_has_no_separate_ablation_tables_and_two_have_their_own() {
        let md = report_md(&study(false), &[]);
        assert!(!md.contains("## Ablation"), "{md}");
        assert!(
            md.contains("column per value of `scan_matcher.sigma_xy`"),
            "{md}"
        );
        let md = report_md(&study(true), &[]);
        let ablation = section(
            &md,
            "Ablation of `scan_matcher.sigma_xy`: ATE RMSE (translation) (m)",
        );
        // Only the pipeline the parameter applies to, only where there is ground truth.
        assert_eq!(
            ablation[0], "| `scan_matcher.sigma_xy` | tinySLAM, office |",
            "{md}"
        );
        assert_eq!(ablation[2], "| 0.05 | 0.050 ± 0.000 |", "{md}");
        assert_eq!(
            md.matches("## Ablation of `cell_model.span`").count(),
            2,
            "{md}"
        );
    }
}
