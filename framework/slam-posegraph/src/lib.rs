//! Planar pose graphs as files and as optimisation problems: g2o and TORO readers and a g2o
//! writer ([`io`]), the pose-graph residual, robust cost and graph checks every optimiser shares
//! ([`cost`]), sparse pose adjustment ([`spa`]), SE-Sync's objective and g2o's χ² ([`sesync`]),
//! chordal and odometry initialisation ([`init`]), the Lagrangian-dual optimality certificate
//! ([`certificate`]), robust kernels, graduated non-convexity and the outlier injector
//! ([`robust`]), and the sparse Cholesky helpers they and the optimizers share ([`spd`]).
//!
//! A library: the optimizer plugins (`none`, `sparse_pose_adjustment`, `sdp_relaxation`) are
//! thin wrappers over it, and the engine, `slam optimize` and the conformance checks use it
//! directly.

pub mod certificate;
pub mod init;
pub mod io;
mod lsq;
pub mod robust;
pub mod sesync;
pub mod solve;
pub mod spa;
pub mod spd;
pub mod staircase;
pub mod synthetic;
