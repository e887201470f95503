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
mod guard;
mod odometry;
mod optimize;
mod output;
mod retry;
mod run;
mod stages;

pub use guard::{EngineError, guarded};
pub use odometry::OdometryTrack;
pub use output::{FallbackOutcome, OptimizationCertificate, RunOutput, StageTimings};
pub use run::{Progress, run, run_continuing};
pub use stages::Stages;
