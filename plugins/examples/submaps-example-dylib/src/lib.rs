//! A map store that closes loops, loaded at run time (`libslam_submaps_example.so`): the
//! `slam-submaps` library's store registered as `library_submap_graph`. The host hands it the
//! pipeline's `[loop_closure]` through the ABI, its matchers staying in the host, so a store
//! written outside the framework runs the searches its pipeline names like a built-in one.

use slam_core::capabilities::Capability;
use slam_core::{PluginFactory, Stage, StageKind, factory};
use slam_submaps::{SubmapGraphStore, SubmapParams};

pub fn plugins() -> Vec<Box<dyn PluginFactory>> {
    vec![
        factory::<SubmapParams>(
            StageKind::MapStore,
            "library_submap_graph",
            env!("CARGO_PKG_VERSION"),
            "the submap graph store, from a plugin library",
            |p, _seed| Ok(Stage::MapStore(Box::new(SubmapGraphStore::new(p)))),
        )
        .with_capabilities(&[
            (Capability::KeepsHypotheses, false),
            (Capability::NeedsStochasticTracker, false),
            (Capability::NeedsLikelihood, false),
            (Capability::SubmitsPoseGraphs, true),
            (Capability::ClosesLoops, true),
        ]),
    ]
}

slam_abi::export_plugin!(plugins);
