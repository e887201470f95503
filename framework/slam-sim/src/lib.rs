/*!
Deterministic simulator of a wheeled robot with a planar laser scanner in a floor plan.

It is the framework's built-in input and gives ground truth, so SLAM pipelines can be tested
for accuracy without external data:

```
let cfg = slam_sim::SimConfig { duration_s: Some(2.0), ..Default::default() };
let out = slam_sim::simulate_sensors(&cfg).unwrap();
assert_eq!(out.scans.len(), 20);
assert_eq!(out.ground_truth.len(), 20);
```

[`simulate`] wraps the same output in a `slam_io::Log` (feature `log`, on by default);
without the feature the crate does not depend on slam-io and its readers' libraries, which is
what the stage-level conformance kit (`slam-conformance-core`) builds on.

The same [`SimConfig`] (including its seed) gives bit-identical output on every machine:
noise comes from seeded ChaCha8 streams, the computation is sequential, and trigonometry uses
the portable `libm` crate rather than the platform's math library.
*/
mod config;
mod error;
mod geom;
mod motion;
mod raycast;
mod sim;
mod world;

pub use config::SimConfig;
pub use error::SimError;
pub use raycast::RayCaster;
#[cfg(feature = "log")]
pub use sim::{SimOutput, simulate};
pub use sim::{SimScan, SimSensors, simulate_sensors};
pub use world::{Bounds, Segment, World, render_world};
