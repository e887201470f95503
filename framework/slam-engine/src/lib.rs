/*!
The engine: runs the six stages of a pipeline over a log, scan by scan.

See `docs/architecture.md` for how a scan flows through the stages. The engine has no
knowledge of any particular SLAM system: tinySLAM, GMapping and Cartographer differ only in
the plugins they are built from.

Every stage call goes through [`guarded`], which turns a panic into an error naming the plugin.
Hypotheses are matched and maps updated in parallel with rayon; results are gathered in
hypothesis order and all randomness is drawn from named streams, so a run is bit-identical
whatever the thread count.
*/
mod between;
pub mod crash;
mod engine;
mod odometry;
mod retry;

pub use engine::{
    EngineError, FallbackOutcome, OptimizationCertificate, Progress, RunOutput, StageTimings,
    Stages, guarded, run, run_continuing,
};
pub use odometry::OdometryTrack;
