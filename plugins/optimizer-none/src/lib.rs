/*!
Optimizer plugin `"none"`: returns the poses unchanged, but reports the graph's true cost.

The reported cost is `½ Σ ρ(eᵀ Ω e)` over the usual pose-graph residual
`e = t2v(Z⁻¹ · (Xᵢ⁻¹ · Xⱼ))`, ρ the edge's robust kernel (identity for `RobustKernel::None`),
the convention of `sparse_pose_adjustment` (and Ceres), so a no-op run reports the same figure
a real optimiser would start from. The residual, the cost ([`slam_core::pose_graph::graph_cost`],
the sum without the ½) and the graph checks are the library's, which every optimiser shares.
*/

use slam_core::capabilities::Capability;
use slam_core::pose_graph::{graph_cost, validate_graph};
use slam_core::stages::{OptimizeReport, Optimizer, PoseGraphView};
use slam_core::{Result, Stage, StageKind, factory};

slam_core::params! {
    /// The `none` optimizer has no parameters.
    pub struct NoneParams {}
}

/// The `none` optimizer.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NoneOptimizer;

impl Optimizer for NoneOptimizer {
    fn optimize(&mut self, graph: &PoseGraphView<'_>) -> Result<OptimizeReport> {
        validate_graph(graph)?;
        let cost = 0.5 * graph_cost(graph)?;
        Ok(OptimizeReport {
            poses: graph.poses.to_vec(),
            iterations: 0,
            initial_cost: cost,
            final_cost: cost,
            // Nothing was attempted, so nothing failed to converge.
            converged: true,
        })
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![
        factory::<NoneParams>(
            StageKind::Optimizer,
            "none",
            env!("CARGO_PKG_VERSION"),
            "Leaves the pose graph unchanged and reports its cost",
            |_p, _seed| Ok(Stage::Optimizer(Box::new(NoneOptimizer))),
        )
        .with_capabilities(&[(Capability::Optimizes, false)]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use slam_core::params::ParamValues;
    use slam_core::pose_graph::fixtures::square_graph as graph;

    #[test]
    fn reports_unchanged_poses_and_true_cost() {
        let g = graph();
        let r = NoneOptimizer.optimize(&g.view()).unwrap();
        assert_eq!(r.poses, g.poses);
        assert_eq!(r.iterations, 0);
        assert!(r.converged);
        // ½(0.01 + 0.01 (edge 0) + 1.0 (edge 1) + 0 (edge 2)).
        assert!((r.initial_cost - 0.51).abs() < 1e-12, "{}", r.initial_cost);
        assert_eq!(r.initial_cost, r.final_cost);
    }

    #[test]
    fn bad_graphs_are_errors() {
        let mut g = graph();
        g.edges[0].to = 7;
        assert!(NoneOptimizer.optimize(&g.view()).is_err());
        let mut g = graph();
        g.fixed.pop();
        assert!(NoneOptimizer.optimize(&g.view()).is_err());
    }

    #[test]
    fn factory_builds_the_optimizer() {
        let f = &plugins()[0];
        let info = f.info();
        assert_eq!(
            (info.kind, info.name.as_str(), info.params.len()),
            (StageKind::Optimizer, "none", 0)
        );
        assert!(matches!(
            f.create(&ParamValues::default(), 0).unwrap(),
            Stage::Optimizer(_)
        ));
    }
}
