/*!
Scan-matching algorithms of Cartographer 2D, shared by the matcher plugins and the map stores
that match scans themselves (loop closure): a library, not a plugin.

* [`filter`]: the voxel and adaptive voxel filters that prepare a scan's cloud
  (`sensor/internal/voxel_filter.cc`).
* [`dense`]: a dense copy of a window of a grid's layer 0, unobserved cells read as the unknown
  probability; what the correlative searches score against.
* [`correlative`]: the real-time correlative search, exhaustive over a small window
  (`real_time_correlative_scan_matcher_2d.cc`), and the angular step of every correlative
  search.
* [`solver`]: least squares on the bicubic-smoothed grid (`ceres_scan_matcher_2d.cc`, solved
  by Levenberg–Marquardt with analytic Jacobians) and the mean-probability score.
* [`branch_and_bound`]: the fast correlative matcher over a stack of precomputed max-grids
  (`fast_correlative_scan_matcher_2d.cc`), Cartographer's loop-closure search.

Every function reads a [`slam_core::grid::GridView`], so it works on any cell model's layer 0,
and points are in the scan's (base) frame, metres ([`filter::Point`]). The plugins choose the
parameters: `least_squares` (plugins/matcher-least-squares) runs the filters, the optional
correlative search and the least squares; the `submap_graph` store (framework/slam-submaps)
runs branch and bound and a least-squares refinement between nodes and finished submaps.
*/

pub mod branch_and_bound;
pub mod correlative;
pub mod dense;
pub mod filter;
pub mod solver;
#[doc(hidden)]
pub mod test_grids;
