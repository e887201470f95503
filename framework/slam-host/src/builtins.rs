//! The plugins linked into the host. Adding a built-in plugin crate means adding it here.

use slam_core::PluginFactory;

/// Factories of every built-in plugin.
pub fn factories() -> Vec<Box<dyn PluginFactory>> {
    let mut all = Vec::new();
    all.extend(tracker_odometry::plugins());
    all.extend(matcher_monte_carlo::plugins());
    all.extend(matcher_none::plugins());
    all.extend(cells_tinyslam::plugins());
    all.extend(fusion_basic::plugins());
    all.extend(mapstore_single::plugins());
    all.extend(optimizer_none::plugins());
    all.extend(optimizer_sparse::plugins());
    all.extend(optimizer_sdp::plugins());
    all.extend(cells_odds::plugins());
    all.extend(matcher_least_squares::plugins());
    all.extend(mapstore_submaps::plugins());
    // GMapping
    all.extend(cells_hit_mean::plugins());
    all.extend(matcher_hill_climbing::plugins());
    all.extend(mapstore_particles::plugins());
    all.extend(mapstore_particle_graphs::plugins());
    all.extend(tracker_sampled::plugins());
    all.extend(tracker_odometry_model::plugins());
    all.extend(mapstore_frozen_grid::plugins());
    all.extend(cells_read_only::plugins());
    // Scan matchers any pipeline can use as its local matcher or chain.
    all.extend(matcher_correlative::plugins());
    all.extend(matcher_branch_and_bound::plugins());
    // The host's composition of scan matchers (`crate::chain`).
    all.extend(crate::chain::plugins());
    all
}
