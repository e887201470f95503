/*!
Map store `"submap_graph"`: Cartographer 2D's submaps, nodes and pose graph, with the
pipeline's loop closure (`[loop_closure]`, in `pipelines/cartographer.toml` branch and bound
then least squares) searched in the background.

The store is the library `slam-submaps` ([`SubmapGraphStore`], its parameters
[`SubmapParams`]), which the `particle_submap_graphs` store shares; this crate registers it.
*/

use slam_core::capabilities::Capability;
use slam_core::{Stage, StageKind, factory};

pub use slam_submaps::{SubmapGraphStore, SubmapParams};

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![factory::<SubmapParams>(
        StageKind::MapStore,
        "submap_graph",
        env!("CARGO_PKG_VERSION"),
        "Cartographer 2D: two active submaps, motion filter, the [loop_closure] constraint search in the background, pose graph",
        |p, _seed| Ok(Stage::MapStore(Box::new(SubmapGraphStore::new(p)))),
    )
    .with_capabilities(&[
        (Capability::KeepsHypotheses, false),
        (Capability::NeedsStochasticTracker, false),
        (Capability::NeedsLikelihood, false),
        (Capability::SubmitsPoseGraphs, true),
        (Capability::ClosesLoops, true),
    ])]
}

#[cfg(test)]
mod tests {
    use super::*;
    use slam_core::params::ParamValues;

    #[test]
    fn factory_builds_the_store() {
        let f = &plugins()[0];
        let info = f.info();
        assert_eq!(
            (info.kind, info.name.as_str()),
            (StageKind::MapStore, "submap_graph")
        );
        assert!(matches!(
            f.create(&ParamValues::defaults(&info.params), 0).unwrap(),
            Stage::MapStore(_)
        ));
    }
}
