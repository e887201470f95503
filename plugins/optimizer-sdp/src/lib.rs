/*!
Optimizer plugin `"sdp_relaxation"`: planar pose-graph optimisation by its semidefinite
relaxation, solved by clarabel's interior-point method on the PSD cone, without initialisation.

The problem is SE-Sync's (Rosen et al., IJRR 2019) objective `F = tr(YᵀQY)` with
`Yᵢ = [Rᵢᵀ; tᵢᵀ]` and Q the 3n×3n connection Laplacian of the graph
([`slam_posegraph::certificate`]), with the weights of
[`slam_posegraph::sesync::chordal_weights`]: `F = Σ τ‖tⱼ − tᵢ − Rᵢt̃‖² + Ω_θθ (2 sin(eθ/2))²`,
`τ = 2 / tr(Ω_tt⁻¹)`, which is SE-Sync's F on the isotropic graph `slam optimize` builds.
Its Lagrangian dual is the semidefinite program

```text
maximise Σᵢ tr Λᵢ   over symmetric 2×2 Λᵢ   subject to   S(Λ) = Q − blkdiag(Λᵢ ⊕ 0) ⪰ 0,
```

whose own dual is the Shor relaxation `min tr(QZ)`, `Z ⪰ 0`, rotation blocks `Zᵢᵢ = I₂` —
the real 2×2-block relaxation of SE-Sync / Cartan-Sync (Briales & Gonzalez-Jimenez, RA-L 2017,
the homogeneous form that keeps the translations instead of eliminating them). It is solved in
this dual (multiplier) form because it has 3n variables and one PSD cone of order 3n − 1 whose
sparsity is the graph's (node 0's translation row is removed: that fixes the translation gauge
and makes the cone's data sparse), so clarabel's chordal decomposition splits the cone along
the graph's cliques; the eliminated-translation form has a dense reduced Q and no such
structure.

Rounding (the relaxation's solution to poses): by complementary slackness the relaxation's
solution Z lies in the null space of S(Λ*), which when the relaxation is exact is spanned by the
columns of the optimal Y (2 directions after the gauge). The plugin computes S's two
lowest eigenvectors by shift-and-invert subspace iteration (sparse Cholesky), takes their
rotation rows U (2n×2), whitens U so that `Σ UᵢᵀUᵢ = n I` (then U = Y_R·O with O ∈ O(2)),
flips one column if most blocks have a negative determinant (the reflection fix), projects
each 2×2 block onto SO(2), and recovers the translations by linear least squares with those
rotations ([`slam_posegraph::init::translations`]). The result is aligned with the anchor (the
fixed node, or node 0). When the relaxation is tight the rounded poses are the global optimum,
and `slam_posegraph::certificate::certify` confirms it; when it refuses them,
`refine_iterations` > 0 polishes them with Levenberg–Marquardt on F (the interior-point
solution is accurate to its tolerance only). A certified rounding is returned unpolished.

Costs in the report follow the optimizer contract (`½ Σ ρ(eᵀΩe)` with the graph's own
information); what is minimised is F above (isotropic translation weight, chordal heading
residual), robust kernels ignored. The data are scaled to unit mean diagonal before the solve.
*/

use slam_core::capabilities::Capability;
use slam_core::{Stage, StageKind, factory};

#[cfg(feature = "sdp")]
mod relaxation;
#[cfg(feature = "sdp")]
pub use relaxation::{SdpOutcome, SdpRelaxation};

slam_core::params! {
    /// Parameters of the `sdp_relaxation` optimizer.
    pub struct SdpParams {
        /// Largest graph (nodes) the relaxation is attempted on; bigger graphs are refused with
        /// an error instead of exhausting time and memory. Default 1200: CSAIL (1045 nodes) and
        /// KITTI 06/07 (1101) take ≈30 s of CPU and 0.4–0.5 GB; a denser intel prefix of 800
        /// nodes ≈1 min and 0.6 GB (docs/pose-graphs.md).
        max_nodes: u32 = 1200, range(1, 1000000);
        /// Interior-point iteration limit. Default 200, clarabel's `max_iter`.
        max_iterations: u32 = 200, range(1, 100000);
        /// Duality-gap (absolute and relative) and feasibility tolerance of the interior-point
        /// solve. Default 1e-8, clarabel's `tol_gap_abs`, `tol_gap_rel` and `tol_feas`.
        tolerance: f64 = 1e-8, range(1e-14, 1e-2);
        /// Levenberg–Marquardt iterations on F from the rounded poses when the certificate
        /// refuses them (0: return the rounding as it is). Default 20.
        refine_iterations: u32 = 20, range(0, 100000);
    }
}

/// Validated settings of one optimizer instance.
#[derive(Clone, Debug, PartialEq)]
pub struct SdpSettings {
    pub max_nodes: usize,
    pub max_iterations: u32,
    pub tolerance: f64,
    pub refine_iterations: u32,
}

impl From<&SdpParams> for SdpSettings {
    fn from(p: &SdpParams) -> Self {
        SdpSettings {
            max_nodes: p.max_nodes as usize,
            max_iterations: p.max_iterations,
            tolerance: p.tolerance,
            refine_iterations: p.refine_iterations,
        }
    }
}

impl Default for SdpSettings {
    fn default() -> Self {
        SdpSettings::from(&SdpParams::default())
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![
        factory::<SdpParams>(
            StageKind::Optimizer,
            "sdp_relaxation",
            env!("CARGO_PKG_VERSION"),
            SUMMARY,
            build,
        )
        .with_capabilities(&[(Capability::Optimizes, true)]),
    ]
}

#[cfg(feature = "sdp")]
const SUMMARY: &str = "Semidefinite relaxation of planar pose-graph optimisation (clarabel), rounded to poses; global optimum when tight";
#[cfg(not(feature = "sdp"))]
const SUMMARY: &str = "Semidefinite relaxation of planar pose-graph optimisation (clarabel); NOT IN THIS BUILD (needs libopenblas-dev and --features sdp)";

#[cfg(feature = "sdp")]
fn build(p: SdpParams, _seed: u64) -> slam_core::Result<Stage> {
    Ok(Stage::Optimizer(Box::new(SdpRelaxation::new(
        SdpSettings::from(&p),
    ))))
}

/// Refused at assembly, before a run starts, so that no result is lost to a missing solver.
#[cfg(not(feature = "sdp"))]
fn build(_: SdpParams, _seed: u64) -> slam_core::Result<Stage> {
    Err(slam_core::SlamError::new(NOT_IN_THIS_BUILD))
}

/// Why `sdp_relaxation` cannot run in a build without the `sdp` feature, and how to get it.
pub const NOT_IN_THIS_BUILD: &str = "sdp_relaxation is not in this build: it needs BLAS/LAPACK \
     (Debian/Ubuntu: apt-get install libopenblas-dev) and the `sdp` feature \
     (cargo build --release -p slam-cli --features sdp)";

/// Whether this build can run the relaxation.
pub const AVAILABLE: bool = cfg!(feature = "sdp");
