//! Sweeps and ablation studies: a sweep file declares axes (pipelines, parameter values,
//! datasets, seeds); this crate reads it, plans the cross product with stable run ids,
//! stores finished runs atomically, merges stored results and writes reports (results.csv,
//! report.md with tables laid out as Filatov et al.'s comparison, and plots).
//!
//! Running a run is the caller's business (the `slam` binary runs each as a child process
//! of itself); this crate only defines what is planned and what is stored.

pub mod plan;
pub mod plots;
pub mod record;
pub mod report;
pub mod spec;

pub use plan::{RunSpec, Shard, check_applicable, plan, plan_with, run_id};
pub use record::{METRICS, PlanFile, RunRecord, Started, Status, TrajectoryResult};
pub use report::{Counts, Merged, merge, results_csv, write_report};
pub use spec::{PipelineAxis, Sweep, Trajectory, parse_sweep, read_sweep};
