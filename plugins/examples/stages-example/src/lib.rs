/*!
Example plugins of the four stage kinds besides scan matchers and optimizers, written as a
third party would write them: the crate depends only on `slam-core`, and `stages-example-dylib`
exports it for loading at run time. The host's tests check that each, loaded from the library,
passes the conformance checks, maps the simulator's office drive within the reference
pipeline's error bound, and gives the bit-identical trajectory of the same code linked in.

- [`BetaCells`] (`example_beta_cells`, cell model): a cell's occupancy is the posterior mean
  of a Beta prior on hit and miss counts weighted by the insertion quality, counts capped so
  that old evidence can be outweighed.
- [`Keyframes`] (`example_keyframes`, map store): one grid, but a scan is inserted only when
  the pose moved far enough from the last inserted one; every processed scan is still in the
  trajectory.
- [`BlendedOdometry`] (`example_blended_odometry`, tracker): the odometry increment blended with
  the corrected motion of the previous interval (which carries the matcher's corrections of
  odometry drift), with tinySLAM's travel gate.
- [`GatedFusion`] (`example_gated_fusion`, fusion): the matcher's pose unless it jumped
  implausibly far from the prediction, in which case the prediction, inserted with a lower
  quality.
*/

mod cells;
mod fusion;
mod store;
mod tracker;

pub use cells::{BetaCells, BetaCellsParams};
pub use fusion::{GatedFusion, GatedFusionParams};
pub use store::{Keyframes, KeyframesParams};
pub use tracker::{BlendedOdometry, BlendedOdometryParams};

use slam_core::{PluginFactory, Stage, StageKind, factory};

/// The plugins of this crate: what the host registers when it links or loads it.
pub fn plugins() -> Vec<Box<dyn PluginFactory>> {
    vec![
        factory::<BetaCellsParams>(
            StageKind::CellModel,
            "example_beta_cells",
            env!("CARGO_PKG_VERSION"),
            "Example: Beta-posterior occupancy from quality-weighted hit and miss counts",
            |p, _seed| Ok(Stage::CellModel(Box::new(BetaCells::new(p)))),
        ),
        factory::<KeyframesParams>(
            StageKind::MapStore,
            "example_keyframes",
            env!("CARGO_PKG_VERSION"),
            "Example: one grid; scans inserted only at keyframes (after enough motion)",
            |p, _seed| Ok(Stage::MapStore(Box::new(Keyframes::new(p)))),
        ),
        factory::<BlendedOdometryParams>(
            StageKind::Tracker,
            "example_blended_odometry",
            env!("CARGO_PKG_VERSION"),
            "Example: odometry blended with the previous corrected motion, travel-gated",
            |p, _seed| Ok(Stage::Tracker(Box::new(BlendedOdometry::new(p)))),
        ),
        factory::<GatedFusionParams>(
            StageKind::Fusion,
            "example_gated_fusion",
            env!("CARGO_PKG_VERSION"),
            "Example: the matcher's pose unless it jumped implausibly far from the prediction",
            |p, _seed| Ok(Stage::Fusion(Box::new(GatedFusion::new(p)))),
        ),
    ]
}
