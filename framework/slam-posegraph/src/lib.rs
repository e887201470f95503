//! Planar pose graphs as files and as optimisation problems: g2o and TORO readers and a g2o
//! writer ([`io`]), SE-Sync's objective and g2o's χ² ([`sesync`]), chordal and odometry
//! initialisation ([`init`]), the Lagrangian-dual optimality certificate ([`certificate`]), and the
//! sparse Cholesky helpers they and the optimizers share ([`spd`]).

pub mod certificate;
pub mod init;
pub mod io;
mod lsq;
pub mod sesync;
pub mod solve;
pub mod spd;
pub mod synthetic;
