/*!
Optimizer plugin `"sparse_pose_adjustment"`: sparse pose adjustment of a planar pose graph
(Konolige et al., IROS 2010, as Cartographer solves its optimisation with Ceres):
Levenberg–Marquardt on every edge's residual with analytic SE(2) Jacobians and sparse
Cholesky, Huber edges by IRLS weights, Ceres's step control and stopping tests.

The solver is the library's ([`slam_posegraph::spa`], with which the `sdp_relaxation` plugin
also refines its rounding); this crate is the plugin: its parameters ([`SpaParams`], read into
[`SpaSettings`]) and its registration.
*/

use slam_core::capabilities::Capability;
use slam_core::{Stage, StageKind, factory};
use slam_posegraph::spa::{RotationError, SpaSettings, SparsePoseAdjustment};

slam_core::params! {
    /// Parameters of the `sparse_pose_adjustment` optimizer.
    pub struct SpaParams {
        /// Maximum Levenberg–Marquardt iterations (accepted or rejected steps). Default 50:
        /// Cartographer's `optimization_problem.ceres_solver_options.max_num_iterations`.
        max_iterations: u32 = 50, range(1, 100000);
        /// Stop when a step lowers the cost by less than this fraction. Default 1e-6, Ceres's
        /// `function_tolerance`.
        function_tolerance: f64 = 1e-6, range(0.0, 1.0);
        /// Stop when the largest gradient component is below this. Default 1e-10, Ceres's
        /// `gradient_tolerance`.
        gradient_tolerance: f64 = 1e-10, range(0.0, 1e6);
        /// Stop when the step is shorter than this times (|x| + this). Default 1e-8, Ceres's
        /// `parameter_tolerance`.
        parameter_tolerance: f64 = 1e-8, range(0.0, 1.0);
        /// Initial damping λ (the step solves (H + λ·diag H) Δ = −g). Default 1e-4, the inverse of
        /// Ceres's `initial_trust_region_radius`.
        initial_lambda: f64 = 1e-4, range(1e-16, 1e16);
        /// Heading residual: "angle" (eθ, g2o and Cartographer) or "chordal" (2 sin(eθ/2), the
        /// rotation term of SE-Sync's objective).
        rotation_error: String = "angle".to_string(), one_of("angle", "chordal");
    }
}

impl From<&SpaParams> for SpaSettings {
    fn from(p: &SpaParams) -> Self {
        SpaSettings {
            max_iterations: p.max_iterations,
            function_tolerance: p.function_tolerance,
            gradient_tolerance: p.gradient_tolerance,
            parameter_tolerance: p.parameter_tolerance,
            initial_lambda: p.initial_lambda,
            rotation_error: if p.rotation_error == "chordal" {
                RotationError::Chordal
            } else {
                RotationError::Angle
            },
        }
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![
        factory::<SpaParams>(
            StageKind::Optimizer,
            "sparse_pose_adjustment",
            env!("CARGO_PKG_VERSION"),
            "Sparse pose adjustment: Levenberg-Marquardt with sparse Cholesky, Huber edges",
            |p, _seed| {
                Ok(Stage::Optimizer(Box::new(SparsePoseAdjustment::new(
                    SpaSettings::from(&p),
                ))))
            },
        )
        .with_capabilities(&[(Capability::Optimizes, true)]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The library's defaults are the plugin's.
    #[test]
    fn default_settings_are_the_default_parameters() {
        assert_eq!(
            SpaSettings::from(&SpaParams::default()),
            SpaSettings::default()
        );
        let chordal = SpaParams {
            rotation_error: "chordal".into(),
            ..Default::default()
        };
        assert_eq!(
            SpaSettings::from(&chordal).rotation_error,
            RotationError::Chordal
        );
    }
}
