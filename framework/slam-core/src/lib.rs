/*!
Stage contracts and shared types of the SLAM framework.

Plugin authors implement the plain Rust traits in [`stages`] and describe their plugins with a
[`plugin::PluginFactory`] (usually through [`plugin::factory`] and a [`params!`] struct).
`slam-abi` carries the same traits across a stable ABI, so one implementation serves both
statically linked built-ins and libraries loaded at run time.

Shared types: [`Pose2`], scans as [`ScanView`]s of classified [`scan::Beam`]s, tiled layered
grids ([`grid::TiledGrid`]) seen through [`grid::GridView`]s, seeded random streams ([`rng`]).
*/
pub mod capabilities;
pub mod contract;
pub mod datasets;
pub mod error;
pub mod geometry;
pub mod grid;
pub mod loop_closure;
pub mod memory;
pub mod params;
pub mod plugin;
pub mod pose_graph;
pub mod rng;
pub mod rounding;
pub mod scan;
pub mod stages;

pub use error::{Result, SlamError};
pub use geometry::{Pose2, StampedPose, normalize_angle};
pub use plugin::{PluginFactory, PluginInfo, Stage, StageKind, factory};
pub use scan::{Beam, Scan, ScanView};
