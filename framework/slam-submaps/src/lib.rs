/*!
Cartographer 2D's submap graph: submaps, nodes and pose graph
(`mapping/2d/submap_2d.cc`, `mapping/internal/motion_filter.cc`,
`mapping/internal/2d/pose_graph_2d.cc`, `mapping/internal/constraints/constraint_builder_2d.cc`,
`mapping/internal/optimization/optimization_problem_2d.cc`), a [`MapStore`].

A library, not a plugin: the `submap_graph` map store (plugins/mapstore-submaps) registers
[`SubmapGraphStore`] with its parameters [`SubmapParams`], and the `particle_submap_graphs`
store (plugins/mapstore-particle-graphs) gives each of its particles one.

Local SLAM. The tracker and the matcher work in the *local* frame. Every matched scan passes the
motion filter (`update`): a scan at most 5 s, 0.2 m and 1° from the last node is not inserted
(the store hands out no insertion targets for it); any other scan becomes a *node*, inserted into
the two active submaps (`ActiveSubmaps2D`): a new submap starts when the newest holds
`num_range_data` scans, and the older one is finished at twice that and leaves the active pair.
The matcher matches against the older active submap (`matching_grid`).

Global SLAM. Every node gets an intra-submap constraint to each submap it was inserted into.
In `end_step`, a new node is matched against every finished submap, and a newly finished
submap against every node not in it; each pair within the loop closure's
`max_constraint_distance` passes the submap's fixed-ratio sampler (its `sampling_ratio`), then
the loop closure the host built from the pipeline's `[loop_closure]`
([`slam_core::loop_closure`]: Cartographer's branch-and-bound search, its `min_score` gate and
least-squares refinement in `pipelines/cartographer.toml`) gives an inter-submap (loop-closure)
constraint with a Huber loss. Its steps prepare each finished submap once (branch and bound's
precomputation stack) when the submap is first matched. The pairs are matched on a background
pool while local SLAM goes on ([`background`]) and joined before the next pose graph is built,
their constraints kept in the order the pairs were sampled, so the outcome does not depend on
threads or timing. A store given no loop closure searches no pairs.
Every `optimize_every_n_nodes` nodes, and after `finish`, `pose_graph` hands out the graph:
submap poses and node poses (the first submap fixed), intra- and inter-submap constraints, and
between consecutive nodes their local-SLAM relative pose and their odometry.

The store is told each step's scan and motion input (`observe`, before `update`): a node's
cloud for loop closure is the scan's returns within the loop closure's range bounds,
voxel-filtered and adaptively voxel-filtered by its keys (Cartographer's node cloud), and the
odometry between nodes is the composition of the motion inputs' odometry increments (none
once an interval has none). A step updated unobserved makes a node without a cloud or
odometry.

`pose` is the local pose, `map_pose` the global pose through the latest local-to-global
transform, `trajectory` every processed scan hung from its node at the optimised node pose,
and `output_grid` the submaps composed at their optimised poses.

Saved states (docs/saved-state.md): `save_state` writes the submaps (every one finished, as
Cartographer finishes a trajectory before serialising it), nodes with their clouds, the
constraints, the scans' records and where each trajectory's nodes start. `load_state` takes
them as frozen: their submaps and nodes are held fixed in every later graph, and the next scan
starts a new trajectory with its own first node and submaps, in the same local frame from the
saved last pose. The new trajectory is linked to the frozen one by the local-SLAM and odometry
edges from the saved last node to its first node, and by loop closures: its nodes are matched
against the frozen finished submaps, and its finished submaps against every node.
*/

mod background;

use std::sync::Arc;

use rayon::prelude::*;
use slam_core::grid::{GridState, GridView, TileKey, TiledGrid};
use slam_core::loop_closure::{LoopClosure, PreparedMaps};
use slam_core::stages::{
    CellLayout, CloudPoint, GraphEdge, HypothesisUpdate, InsertionTarget, MapStore, Observation,
    OptimizeReport, PoseGraph, RobustKernel, StepInfo, TrajectoryPoint,
};
use slam_core::{Pose2, Result, SlamError, normalize_angle};
use slam_scanmatch::branch_and_bound::PrecomputationStack;
use slam_scanmatch::filter::{AdaptiveVoxel, Point, adaptive_voxel_filter, voxel_filter};

use crate::background::{Batch, PairTask};

slam_core::params! {
    /// Parameters of the submap graph (Cartographer 2D defaults): the `submap_graph` store's.
    pub struct SubmapParams {
        /// Cell side, metres. Default 0.05: `submaps.grid_options_2d.resolution`.
        resolution: f64 = 0.05, range(0.01, 1.0);
        /// Scans per submap before the next starts (finished at twice). Default 90:
        /// `submaps.num_range_data`.
        num_range_data: u32 = 90, range(1, 100000);
        /// Motion filter: seconds. Default 5: `motion_filter.max_time_seconds`.
        motion_filter_max_time: f64 = 5.0, range(0.0, 1e6);
        /// Motion filter: metres. Default 0.2: `motion_filter.max_distance_meters`.
        motion_filter_max_distance: f64 = 0.2, range(0.0, 1e6);
        /// Motion filter: radians. Default 1° (0.01745): `motion_filter.max_angle_radians`.
        motion_filter_max_angle: f64 = 0.017_453_292_519_943_295, range(0.0, 7.0);
        /// Nodes between optimisations; 0 optimises only after `finish`. Default 90:
        /// `pose_graph.optimize_every_n_nodes`.
        optimize_every_n_nodes: u32 = 90, range(0, 1000000);
        /// Loop-closure constraint translation weight. Default 1.1e4: `loop_closure_translation_weight`.
        loop_closure_translation_weight: f64 = 1.1e4, range(0.0, 1e12);
        /// Loop-closure constraint rotation weight. Default 1e5: `loop_closure_rotation_weight`.
        loop_closure_rotation_weight: f64 = 1e5, range(0.0, 1e12);
        /// Intra-submap constraint translation weight. Default 5e2: `matcher_translation_weight`.
        matcher_translation_weight: f64 = 5e2, range(0.0, 1e12);
        /// Intra-submap constraint rotation weight. Default 1.6e3: `matcher_rotation_weight`.
        matcher_rotation_weight: f64 = 1.6e3, range(0.0, 1e12);
        /// Consecutive nodes, local SLAM: translation weight. Default 1e5:
        /// `optimization_problem.local_slam_pose_translation_weight`; 0 drops these edges.
        local_slam_pose_translation_weight: f64 = 1e5, range(0.0, 1e12);
        /// Consecutive nodes, local SLAM: rotation weight. Default 1e5.
        local_slam_pose_rotation_weight: f64 = 1e5, range(0.0, 1e12);
        /// Consecutive nodes, odometry: translation weight. Default 1e5:
        /// `odometry_translation_weight`; 0 drops these edges.
        odometry_translation_weight: f64 = 1e5, range(0.0, 1e12);
        /// Consecutive nodes, odometry: rotation weight. Default 1e5.
        odometry_rotation_weight: f64 = 1e5, range(0.0, 1e12);
        /// Huber scale of loop-closure constraints. Default 10: `optimization_problem.huber_scale`.
        huber_scale: f64 = 10.0, range(0.0, 1e12);
        /// A loop-closure constraint counts as a true positive when the optimised poses
        /// violate it by at most this, metres (Hess et al. 2016, Sec. VII: 20 cm).
        precision_translation: f64 = 0.2, range(0.0, 100.0);
        /// ... and by at most this, radians (1°).
        precision_rotation: f64 = 0.017_453_292_519_943_295, range(0.0, 7.0);
        /// Memory the finished submaps' search precomputations (branch and bound's stacks)
        /// may hold, MiB; 0 keeps every one (Cartographer does). Default 128. Over it, the stacks of the
        /// submaps out of the loop closure's reach of the newest node are freed, the farthest
        /// first, and rebuilt when matched again; those within reach are kept:
        /// a match does not depend on whether its map was prepared, so runs are the same to
        /// the bit and the cost is the rebuilds (docs/cartographer.md, "Memory").
        precomputation_budget_mib: f64 = 128.0, range(0.0, 1e6);
        /// Cartographer's pure localization in a loaded state (its
        /// `pure_localization_trimmer` and frozen trajectories; docs/localization.md). Default
        /// false: SLAM. On, the loaded submaps and nodes are frozen, new scans run local SLAM
        /// into temporary submaps of which the last `max_submaps_to_keep` are kept, and loop
        /// closure matches new nodes against the frozen submaps only. Needs a state
        /// (`slam localize --state`, or `slam run --continue`).
        pure_localization: bool = false;
        /// Temporary submaps kept in pure localization, the older trimmed with the nodes
        /// only they hold. Default 3: `pure_localization_trimmer.max_submaps_to_keep`.
        max_submaps_to_keep: u32 = 3, range(2, 100000);
        /// Pure localization: the start in the map frame, "X,Y,THETA" (m, m, rad); empty:
        /// unknown, found by the global search (`slam localize --initial-pose` sets it).
        initial_pose: String = String::new();
        /// Pure localization, while the new trajectory is not connected to the frozen one:
        /// share of (new node, frozen submap) pairs searched over the whole submap. Default
        /// 0.003: `pose_graph.global_sampling_ratio`.
        global_sampling_ratio: f64 = 0.003, range(0.0, 1.0);
        /// The whole-submap search's score gate. Default 0.6:
        /// `constraint_builder.global_localization_min_score`.
        global_localization_min_score: f64 = 0.6, range(0.0, 1.0);
        /// Seconds after the last constraint to a frozen submap during which a new node is
        /// matched in the loop closure's window; later, over whole submaps. Default 10:
        /// `pose_graph.global_constraint_search_after_n_seconds`.
        global_constraint_search_after_n_seconds: f64 = 10.0, range(0.0, 1e9);
        /// Cartographer's overlapping-submaps trimmer (`overlapping_submaps_trimmer_2d`,
        /// off unless configured, as in Cartographer's pose_graph.lua): per cell of the
        /// finished submaps' known cells in the global frame, the `fresh_submaps_count`
        /// newest submaps covering it keep it; a finished submap keeping less than
        /// `min_covered_area` is removed with the nodes only it holds and their constraints.
        /// 0: no trimmer. Cartographer's example value: 1 (docs/cartographer.md, "Memory").
        fresh_submaps_count: u32 = 0, range(0, 65535);
        /// The trimmer's area a finished submap must keep, m². Example value 2.
        min_covered_area: f64 = 2.0, range(0.0, 1e9);
        /// The trimmer runs after an optimisation once more than this many submaps were
        /// added since its last removal. Example value 5.
        min_added_submaps_count: u32 = 5, range(0, 65535);
    }
}

/// A frozen submap's branch-and-bound stack over its whole extent, for the global search of
/// pure localization (Cartographer's `MatchFullSubmap`): the stack, the extent's centre in the
/// grid frame, and half its longer side.
#[derive(Debug)]
pub(crate) struct FullSubmapSearch {
    pub stack: PrecomputationStack,
    pub center: Pose2,
    pub half_width: f64,
}

/// Cartographer's `kMinProbability`: what unobserved cells score in a search.
const UNKNOWN_SCORE: f32 = 0.1;
/// Cartographer's `branch_and_bound_depth` for the full-submap search too.
const FULL_SEARCH_DEPTH: u32 = 7;

fn parse_pose(s: &str) -> Result<Pose2> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| SlamError::new(format!("initial_pose \"{s}\": {e}")))?;
    match v[..] {
        [x, y, t] if v.iter().all(|a| a.is_finite()) => Ok(Pose2::new(x, y, t)),
        _ => Err(SlamError::new(format!(
            "initial_pose \"{s}\" is not three finite numbers X,Y,THETA"
        ))),
    }
}

/// Cartographer's `FixedRatioSampler`: of the pulses so far, let through a share `ratio`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct FixedRatioSampler {
    pulses: u64,
    samples: u64,
}

impl FixedRatioSampler {
    fn pulse(&mut self, ratio: f64) -> bool {
        self.pulses += 1;
        if (self.samples as f64) / (self.pulses as f64) < ratio {
            self.samples += 1;
            true
        } else {
            false
        }
    }
}

/// Clones share what never changes once built (precomputation stacks, node clouds) and the
/// grids' tiles, so a particle set of stores copies little at resampling.
#[derive(Clone, Debug)]
struct Submap {
    /// The submap frame in the local frame: the robot position at creation, no rotation.
    local: Pose2,
    global: Pose2,
    grid: TiledGrid,
    num_range_data: u32,
    finished: bool,
    nodes: Vec<usize>,
    /// Once finished and first matched against: what the loop closure's steps precomputed
    /// over it and its grid, both shared with the background matches.
    search: Option<(Arc<PreparedMaps>, Arc<TiledGrid>)>,
    /// The precomputation freed for the budget, alive while searches handed out before
    /// still hold it: taken back rather than built a second time beside it.
    freed: Option<std::sync::Weak<PreparedMaps>>,
    sampler: FixedRatioSampler,
    /// Removed by the overlapping-submaps trimmer: no grid, no nodes, no constraints, not a
    /// loop-closure candidate, not in the pose graph.
    trimmed: bool,
}

impl Submap {
    /// Bytes its search precomputation holds, 0 without one.
    fn precomputation_bytes(&self) -> usize {
        self.search.as_ref().map_or(0, |(p, _)| p.bytes())
    }
}

#[derive(Clone, Debug)]
struct Node {
    local: Pose2,
    global: Pose2,
    /// The scan's returns in the node frame, loop-closure filtered.
    points: Arc<Vec<CloudPoint>>,
    /// Odometry from the previous node to this one.
    odometry: Option<Pose2>,
    /// The scan's stamp (0 for a loaded node: only pure localization reads it, of new nodes).
    stamp: f64,
    /// Removed with the submaps that held it (overlapping-submaps trimmer): no cloud, no
    /// constraints, not in the pose graph; its scans keep its last optimised pose.
    trimmed: bool,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Intra,
    Inter,
}

/// A constraint: node pose in the submap frame.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Constraint {
    submap: usize,
    node: usize,
    relative: Pose2,
    kind: Kind,
    /// Whether the graph uses it. Always true here; a store holding several of these graphs
    /// may reject loop closures ([`SubmapGraphStore::choose_loop_closures`]).
    accepted: bool,
}

#[derive(Clone, Copy, Debug)]
struct ScanRecord {
    scan_index: u64,
    stamp: f64,
    local: Pose2,
    /// The latest node at or before this scan.
    node: usize,
}

/// The `submap_graph` store.
#[derive(Clone, Debug)]
pub struct SubmapGraphStore {
    p: SubmapParams,
    /// The constraint search the host built from `[loop_closure]`; none searches no pairs.
    loop_closure: Option<Arc<LoopClosure>>,
    layout: Option<CellLayout>,
    submaps: Vec<Submap>,
    /// Active submaps, older first.
    active: Vec<usize>,
    nodes: Vec<Node>,
    scans: Vec<ScanRecord>,
    constraints: Vec<Constraint>,
    /// How many of `constraints` are loop closures (`Kind::Inter`).
    loop_closures: usize,
    pose: Pose2,
    /// Odometry accumulated since the last node, None once an interval had none.
    odometry_since_node: Option<Pose2>,
    /// What `observe` was told of the step being updated: its step number, the scan's returns
    /// within the loop closure's range bounds (base frame) and the motion input.
    observed: Option<(u64, Vec<Point>, slam_core::stages::MotionInput)>,
    /// Motion filter: the last node's local pose and stamp.
    last_node: Option<(Pose2, f64)>,
    /// Set by `update` when the scan becomes a node; consumed by `end_step`.
    new_node: bool,
    newly_finished: Option<usize>,
    nodes_since_optimization: u32,
    want_graph: bool,
    output: Option<TiledGrid>,
    /// Constraint searches still running: each with the length `constraints` had when it was
    /// sampled, where its constraints belong.
    pending: Vec<(usize, Arc<Batch>)>,
    /// Pending batches not yet handed to the pool ([`RELEASE_EVERY`]).
    unreleased: Vec<Arc<Batch>>,
    pairs_matched: u64,
    bnb_evaluations: u64,
    optimizations: u32,
    /// Search precomputations built (a submap's again after it was freed counts again), the
    /// most bytes they held at once, and how many were freed for the budget.
    precomputations_built: u64,
    precomputation_peak: usize,
    precomputations_freed: u64,
    /// The precomputations' bytes and the store's at the end of input, before `finish` freed
    /// the precomputations: what `stats` reports from then on.
    held_at_finish: Option<(usize, usize)>,
    /// First node of each trajectory (a loaded state's, then this run's).
    trajectory_starts: Vec<usize>,
    /// Submaps and nodes of a loaded state: held fixed in the graph.
    frozen: (usize, usize),
    /// First of `scans` processed in this run (the ones before are a loaded state's).
    first_scan: usize,
    /// Whether a state was loaded (pure localization needs one).
    loaded: bool,
    /// Pure localization: the first temporary submap and the first new node not trimmed.
    kept: (usize, usize),
    /// Pure localization: the stamp of the newest node tied to a frozen submap by a
    /// constraint (the start's first node when the start was given), None while unknown.
    last_connection: Option<f64>,
    /// Whether the start was given (pure localization).
    start_known: bool,
    /// Cartographer's per-trajectory `global_localization_samplers_`.
    global_sampler: FixedRatioSampler,
    /// Per submap, its whole-extent search stack, built when first searched globally.
    full_searches: Vec<Option<Arc<FullSubmapSearch>>>,
    /// The graph handed out: graph vertex → (is submap, index).
    graph_vertices: Option<Vec<(bool, usize)>>,
    global_searches: u64,
    submaps_trimmed: u64,
    /// Overlapping-submaps trimmer: the submaps left by its last removal (Cartographer's
    /// `current_submap_count_`), and the nodes and constraints it removed.
    trim_submap_count: usize,
    nodes_trimmed: u64,
    constraints_trimmed: u64,
}

/// Nodes whose pairs are handed to the pool together ([`background::release`]), ordered by
/// submap: on FR079 every 30 nodes took 1–12 % less CPU time than every node (five paired
/// runs), and 60 no less than 30. Only timing depends on it.
const RELEASE_EVERY: usize = 30;

impl SubmapGraphStore {
    pub fn new(p: SubmapParams) -> Self {
        SubmapGraphStore {
            p,
            loop_closure: None,
            layout: None,
            submaps: Vec::new(),
            active: Vec::new(),
            nodes: Vec::new(),
            scans: Vec::new(),
            constraints: Vec::new(),
            loop_closures: 0,
            pose: Pose2::IDENTITY,
            odometry_since_node: Some(Pose2::IDENTITY),
            observed: None,
            last_node: None,
            new_node: false,
            newly_finished: None,
            nodes_since_optimization: 0,
            want_graph: false,
            output: None,
            pending: Vec::new(),
            unreleased: Vec::new(),
            pairs_matched: 0,
            bnb_evaluations: 0,
            optimizations: 0,
            precomputations_built: 0,
            precomputation_peak: 0,
            held_at_finish: None,
            precomputations_freed: 0,
            trajectory_starts: vec![0],
            frozen: (0, 0),
            first_scan: 0,
            loaded: false,
            kept: (0, 0),
            last_connection: None,
            start_known: false,
            global_sampler: FixedRatioSampler::default(),
            full_searches: Vec::new(),
            graph_vertices: None,
            global_searches: 0,
            submaps_trimmed: 0,
            trim_submap_count: 0,
            nodes_trimmed: 0,
            constraints_trimmed: 0,
        }
    }

    /// Whether this store localizes in a loaded state (Cartographer's pure localization).
    fn localizing(&self) -> bool {
        self.p.pure_localization && self.loaded
    }

    /// Local-to-global transform from the newest submap (Cartographer's
    /// `ComputeLocalToGlobalTransform`).
    fn local_to_global(&self) -> Pose2 {
        match self.submaps.last() {
            Some(s) => s.global.compose(&s.local.inverse()),
            None => Pose2::IDENTITY,
        }
    }

    fn defaults(&self) -> Vec<f32> {
        self.layout
            .as_ref()
            .map_or_else(|| vec![0.5], |l| l.defaults.clone())
    }

    /// Cartographer's `MotionFilter::IsSimilar`: whether the pose is too close to the last
    /// node to become one.
    fn is_similar(&self, stamp: f64, pose: &Pose2) -> bool {
        let Some((last, t)) = self.last_node else {
            return false;
        };
        stamp - t <= self.p.motion_filter_max_time
            && (pose.x - last.x).hypot(pose.y - last.y) <= self.p.motion_filter_max_distance
            && normalize_angle(pose.theta - last.theta).abs() <= self.p.motion_filter_max_angle
    }

    /// Adds a node at the current pose: submap bookkeeping and intra-submap constraints.
    fn add_node(&mut self, stamp: f64, returns: Option<&[Point]>) {
        let local = self.pose;
        let n = self.p.num_range_data;
        if self.active.is_empty()
            || self.submaps[*self.active.last().expect("non-empty")].num_range_data == n
        {
            if self.active.len() >= 2 {
                self.active.remove(0);
            }
            let origin = Pose2::new(local.x, local.y, 0.0);
            let global = self.local_to_global().compose(&origin);
            self.submaps.push(Submap {
                local: origin,
                global,
                grid: TiledGrid::new(self.p.resolution, self.defaults()),
                num_range_data: 0,
                finished: false,
                nodes: Vec::new(),
                search: None,
                freed: None,
                sampler: FixedRatioSampler::default(),
                trimmed: false,
            });
            self.active.push(self.submaps.len() - 1);
        }
        let id = self.nodes.len();
        let odometry = self.odometry_since_node.filter(|_| id > 0);
        let points = match (&self.loop_closure, returns) {
            (Some(lc), Some(r)) => Arc::new(Self::node_cloud(lc, r)),
            _ => Arc::default(),
        };
        self.nodes.push(Node {
            local,
            global: self.local_to_global().compose(&local),
            points,
            odometry,
            stamp,
            trimmed: false,
        });
        // A given start ties the new trajectory to the frozen one from its first node.
        if self.localizing() && self.start_known && self.last_connection.is_none() {
            self.last_connection = Some(stamp);
        }
        for &s in &self.active {
            let sm = &mut self.submaps[s];
            sm.num_range_data += 1;
            sm.nodes.push(id);
            self.constraints.push(Constraint {
                submap: s,
                node: id,
                relative: sm.local.between(&local),
                kind: Kind::Intra,
                accepted: true,
            });
        }
        let front = self.active[0];
        if self.submaps[front].num_range_data == 2 * n {
            self.submaps[front].finished = true;
            self.newly_finished = Some(front);
        }
        self.last_node = Some((local, stamp));
        self.odometry_since_node = Some(Pose2::IDENTITY);
        self.new_node = true;
    }

    /// The node's cloud for loop closure: the scan's returns (already within the loop
    /// closure's range bounds), voxel-filtered, then adaptively voxel-filtered, as
    /// Cartographer's trajectory builder makes a node's `filtered_gravity_aligned_point_cloud`.
    fn node_cloud(lc: &LoopClosure, returns: &[Point]) -> Vec<CloudPoint> {
        let p = lc.params();
        adaptive_voxel_filter(
            &voxel_filter(returns, p.voxel_filter_size),
            &AdaptiveVoxel {
                max_length: p.adaptive_max_length,
                min_num_points: p.adaptive_min_num_points as usize,
                max_range: p.adaptive_max_range,
            },
        )
        .into_iter()
        .map(|(x, y)| CloudPoint { x, y })
        .collect()
    }

    /// Candidate pairs of this step, in Cartographer's order, after distance and sampler:
    /// (node, submap, whether searched over the whole submap).
    fn sample_pairs(&mut self) -> Vec<(usize, usize, bool)> {
        let mut pairs = Vec::new();
        let Some(lc) = self.loop_closure.clone() else {
            return pairs;
        };
        let (ratio, distance) = (
            lc.params().sampling_ratio,
            lc.params().max_constraint_distance,
        );
        if self.localizing() {
            // Pure localization: the new node against the frozen submaps only, in the loop
            // closure's window while the trajectories were connected recently
            // (`PoseGraph2D::ComputeConstraint`), else over whole submaps through the
            // trajectory's global sampler. Temporary submaps are trimmed within a few
            // submaps, so they are not searched.
            if !self.new_node {
                return pairs;
            }
            let node = self.nodes.len() - 1;
            let stamp = self.nodes[node].stamp;
            let after = self.p.global_constraint_search_after_n_seconds;
            let connected = self.last_connection.is_some_and(|t| stamp < t + after);
            for s in 0..self.frozen.0 {
                if self.submaps[s].trimmed {
                    continue;
                }
                if connected {
                    let rel = self.submaps[s].global.between(&self.nodes[node].global);
                    if rel.norm() <= distance && self.submaps[s].sampler.pulse(ratio) {
                        pairs.push((node, s, false));
                    }
                } else if self.global_sampler.pulse(self.p.global_sampling_ratio) {
                    pairs.push((node, s, true));
                }
            }
            return pairs;
        }
        let mut consider = |store: &mut Self, node: usize, submap: usize| {
            let rel = store.submaps[submap]
                .global
                .between(&store.nodes[node].global);
            if rel.norm() > distance {
                return;
            }
            if store.submaps[submap].sampler.pulse(ratio) {
                pairs.push((node, submap, false));
            }
        };
        if self.new_node {
            let node = self.nodes.len() - 1;
            for s in 0..self.submaps.len() {
                if self.submaps[s].finished
                    && !self.submaps[s].trimmed
                    && Some(s) != self.newly_finished
                    && !self.submaps[s].nodes.contains(&node)
                {
                    consider(self, node, s);
                }
            }
        }
        if let Some(s) = self.newly_finished {
            for node in 0..self.nodes.len() {
                if !self.nodes[node].trimmed && !self.submaps[s].nodes.contains(&node) {
                    consider(self, node, s);
                }
            }
        }
        pairs
    }

    /// Starts matching the sampled pairs in the background ([`background`]); `join_constraints`
    /// adds their constraints.
    fn compute_constraints(&mut self, pairs: &[(usize, usize, bool)]) -> Result<()> {
        let Some(lc) = self.loop_closure.clone() else {
            return Ok(());
        };
        if pairs.is_empty() {
            return Ok(());
        }
        let mut need: Vec<usize> = pairs
            .iter()
            .map(|&(_, s, _)| s)
            .filter(|&s| self.submaps[s].search.is_none())
            .collect();
        need.sort_unstable();
        need.dedup();
        // Requests, whether served by a build or by taking back a stack a running search
        // still holds: a count that does not depend on the background's timing.
        self.precomputations_built += need.len() as u64;
        need.retain(|&s| {
            let sm = &mut self.submaps[s];
            match sm.freed.take().and_then(|w| w.upgrade()) {
                Some(alive) => {
                    sm.search = Some((alive, Arc::new(sm.grid.clone())));
                    false
                }
                None => true,
            }
        });
        // Once per finished submap, in parallel; never per pair.
        let prepared: Vec<PreparedMaps> = need
            .par_iter()
            .map(|&s| lc.prepare(&self.submaps[s].grid.view()))
            .collect::<Result<_>>()?;
        for (s, pm) in need.into_iter().zip(prepared) {
            let sm = &mut self.submaps[s];
            // Finished: the grid is not written again, so the copy shares every tile.
            sm.search = Some((Arc::new(pm), Arc::new(sm.grid.clone())));
        }
        self.keep_precomputations_within_budget(pairs);
        // Whole-extent stacks of the submaps searched globally, once each.
        let mut full: Vec<usize> = pairs
            .iter()
            .filter(|&&(_, s, g)| g && self.full_searches.get(s).is_none_or(Option::is_none))
            .map(|&(_, s, _)| s)
            .collect();
        full.sort_unstable();
        full.dedup();
        let built: Vec<Option<FullSubmapSearch>> = full
            .par_iter()
            .map(|&s| Self::full_search(&self.submaps[s].grid))
            .collect();
        if self.full_searches.len() < self.submaps.len() {
            self.full_searches.resize(self.submaps.len(), None);
        }
        for (s, f) in full.into_iter().zip(built) {
            self.full_searches[s] = f.map(Arc::new);
        }
        let min_score = self.p.global_localization_min_score;
        self.global_searches += pairs.iter().filter(|p| p.2).count() as u64;
        let tasks = pairs
            .iter()
            .map(|&(node, s, global)| {
                let sm = &self.submaps[s];
                let nd = &self.nodes[node];
                let (prepared, grid) = sm.search.as_ref().expect("built above");
                let full = global.then(|| self.full_searches[s].clone()).flatten();
                PairTask {
                    global: full.map(|f| (f, min_score)),
                    node,
                    submap: s,
                    prepared: Arc::clone(prepared),
                    grid: Arc::clone(grid),
                    points: Arc::clone(&nd.points),
                    submap_local: sm.local,
                    initial: sm.local.compose(&sm.global.between(&nd.global)),
                }
            })
            .collect();
        self.pairs_matched += pairs.len() as u64;
        let batch = Batch::new(tasks, lc);
        self.pending
            .push((self.constraints.len(), Arc::clone(&batch)));
        self.unreleased.push(batch);
        if self.unreleased.len() >= RELEASE_EVERY {
            background::release(&std::mem::take(&mut self.unreleased));
        }
        Ok(())
    }

    /// The whole-extent search of a finished submap's grid; None for an empty grid.
    fn full_search(grid: &TiledGrid) -> Option<FullSubmapSearch> {
        let v = grid.view();
        let (x0, y0, x1, y1) = v.written_bounds()?;
        let res = v.geometry().resolution;
        let (ax, ay) = (x0 as f64 * res, y0 as f64 * res);
        let (bx, by) = (x1 as f64 * res, y1 as f64 * res);
        Some(FullSubmapSearch {
            stack: PrecomputationStack::new(&v, UNKNOWN_SCORE, FULL_SEARCH_DEPTH),
            center: Pose2::new(0.5 * (ax + bx), 0.5 * (ay + by), 0.0),
            half_width: 0.5 * (bx - ax).max(by - ay),
        })
    }

    /// Pure localization's trimmer (Cartographer's `PureLocalizationTrimmer`): of the
    /// temporary submaps, only the newest `max_submaps_to_keep` stay; the older lose their
    /// grids, and the nodes only they held lose their clouds, with every constraint of
    /// either. Trimmed nodes keep their last global pose, from which their scans are
    /// reported. Called with no search pending (constraint indices do not move under one).
    fn trim(&mut self) {
        debug_assert!(self.pending.is_empty());
        let (first, keep) = (self.kept.0, self.p.max_submaps_to_keep as usize);
        let ns = self.submaps.len();
        if ns.saturating_sub(first) <= keep {
            return;
        }
        let from = ns - keep;
        let defaults = self.defaults();
        for s in first..from {
            let sm = &mut self.submaps[s];
            sm.grid = TiledGrid::new(self.p.resolution, defaults.clone());
            sm.search = None;
            sm.freed = None;
            sm.nodes = Vec::new();
            if let Some(f) = self.full_searches.get_mut(s) {
                *f = None;
            }
        }
        self.submaps_trimmed += (from - first) as u64;
        let first_node = self.submaps[from]
            .nodes
            .first()
            .copied()
            .unwrap_or(self.nodes.len());
        for n in &mut self.nodes[self.kept.1..first_node] {
            n.points = Arc::default();
        }
        let (trimmed_nodes, fs) = (self.kept.1..first_node, self.frozen.0);
        debug_assert!(first >= fs);
        self.constraints
            .retain(|c| !(first..from).contains(&c.submap) && !trimmed_nodes.contains(&c.node));
        self.loop_closures = self
            .constraints
            .iter()
            .filter(|c| c.kind == Kind::Inter)
            .count();
        self.kept = (from, first_node);
    }

    /// Cartographer's overlapping-submaps trimmer (`OverlappingSubmapsTrimmer2D::Trim`, then
    /// `PoseGraph2D::TrimmingHandle::TrimSubmap` for each submap it picks). Once more than
    /// `min_added_submaps_count` submaps were added since its last removal, every known cell
    /// of the finished submaps, at their optimised poses, is credited to the
    /// `fresh_submaps_count` freshest submaps covering it (freshness: the newest node
    /// inserted into the submap, which orders as Cartographer's node time within a log and
    /// also across a `--continue` of the same log); a finished submap credited with fewer
    /// than `min_covered_area` / resolution² cells is removed. With it go its constraints,
    /// the nodes no kept submap holds (every node a removed submap held, unless a kept one
    /// holds it too) and their constraints, its grid, its search precomputation and its
    /// node clouds. The older active submap, finished but still the matching grid until the
    /// next node, is counted in the coverage but not removed. Called with no search pending.
    fn trim_overlapping(&mut self) {
        let fresh = self.p.fresh_submaps_count as u16;
        if fresh == 0 {
            return;
        }
        debug_assert!(self.pending.is_empty());
        let live = self.submaps.iter().filter(|s| !s.trimmed).count();
        if live.saturating_sub(self.trim_submap_count) <= self.p.min_added_submaps_count as usize {
            return;
        }
        // The finished submaps, freshest first.
        let mut order: Vec<(usize, usize)> = (0..self.submaps.len())
            .filter_map(|s| {
                let sm = &self.submaps[s];
                let newest = *sm.nodes.iter().max()?;
                (sm.finished && !sm.trimmed).then_some((newest, s))
            })
            .collect();
        order.sort_unstable_by(|a, b| b.cmp(a));
        let res = self.p.resolution;
        let unknown = self.defaults()[0];
        let shift = slam_core::grid::TILE_SHIFT;
        let mask = (slam_core::grid::TILE_SIDE - 1) as usize;
        // Per global cell, how many fresher submaps cover it, in tiles of the output grid.
        let mut coverage: std::collections::HashMap<(i32, i32), Box<[u16]>> =
            std::collections::HashMap::new();
        let mut covered = vec![0u64; self.submaps.len()];
        for &(_, s) in &order {
            let sm = &self.submaps[s];
            let t = sm.global.compose(&sm.local.inverse());
            let (sin, cos) = t.theta.sin_cos();
            let view = sm.grid.view();
            let layers = view.layers() as usize;
            for (key, cells) in view.written_tiles() {
                for c in 0..slam_core::grid::TILE_CELLS {
                    if cells[c * layers] == unknown {
                        continue;
                    }
                    let ix = (key.tx << shift) + (c & mask) as i32;
                    let iy = (key.ty << shift) + (c >> shift) as i32;
                    let (x, y) = ((ix as f64 + 0.5) * res, (iy as f64 + 0.5) * res);
                    let gx = ((t.x + cos * x - sin * y) / res).floor() as i32;
                    let gy = ((t.y + sin * x + cos * y) / res).floor() as i32;
                    let tile = coverage
                        .entry((gx >> shift, gy >> shift))
                        .or_insert_with(|| vec![0u16; slam_core::grid::TILE_CELLS].into());
                    let n = &mut tile[((gy as usize & mask) << shift) | (gx as usize & mask)];
                    if *n < fresh {
                        *n += 1;
                        covered[s] += 1;
                    }
                }
            }
        }
        // Cartographer passes the area over the cell area as its integer cell count.
        let min_cells = (self.p.min_covered_area / (res * res)) as u64;
        let removed: Vec<bool> = (0..self.submaps.len())
            .map(|s| {
                let sm = &self.submaps[s];
                sm.finished && !sm.trimmed && !self.active.contains(&s) && covered[s] < min_cells
            })
            .collect();
        let count = removed.iter().filter(|&&r| r).count();
        self.trim_submap_count = live - count;
        if count == 0 {
            return;
        }
        // Nodes held by a removed submap and by no kept one (intra-submap constraints).
        let nn = self.nodes.len();
        let (mut in_removed, mut in_kept) = (vec![false; nn], vec![false; nn]);
        for c in self.constraints.iter().filter(|c| c.kind == Kind::Intra) {
            if removed[c.submap] {
                in_removed[c.node] = true;
            } else {
                in_kept[c.node] = true;
            }
        }
        let node_removed: Vec<bool> = (0..nn).map(|n| in_removed[n] && !in_kept[n]).collect();
        let before = self.constraints.len();
        self.constraints
            .retain(|c| !removed[c.submap] && !node_removed[c.node]);
        self.constraints_trimmed += (before - self.constraints.len()) as u64;
        self.loop_closures = self
            .constraints
            .iter()
            .filter(|c| c.kind == Kind::Inter)
            .count();
        let defaults = self.defaults();
        for s in (0..self.submaps.len()).filter(|&s| removed[s]) {
            let sm = &mut self.submaps[s];
            sm.grid = TiledGrid::new(res, defaults.clone());
            sm.search = None;
            sm.freed = None;
            sm.nodes = Vec::new();
            sm.trimmed = true;
            if let Some(f) = self.full_searches.get_mut(s) {
                *f = None;
            }
        }
        for n in (0..nn).filter(|&n| node_removed[n]) {
            let node = &mut self.nodes[n];
            node.points = Arc::default();
            node.trimmed = true;
            self.nodes_trimmed += 1;
        }
        self.submaps_trimmed += count as u64;
    }

    /// Bytes the map holds: the submaps' allocated grid tiles, the nodes' clouds and the
    /// search precomputations (branch and bound's stacks, pure localization's whole-submap
    /// stacks). Not the per-scan records of the trajectory (tens of bytes a scan).
    fn memory_bytes(&self) -> usize {
        let tile = self.defaults().len() * slam_core::grid::TILE_CELLS * std::mem::size_of::<f32>();
        let grids: usize = self
            .submaps
            .iter()
            .map(|s| s.grid.allocated_tiles() * tile)
            .sum();
        let clouds: usize = self
            .nodes
            .iter()
            .map(|n| n.points.len() * std::mem::size_of::<CloudPoint>())
            .sum();
        let full: usize = self
            .full_searches
            .iter()
            .flatten()
            .map(|f| f.stack.bytes())
            .sum();
        grids + clouds + self.precomputation_bytes() + full
    }

    /// The global poses of a graph's vertices, each a submap (`true`) or a node by index.
    fn vertex_poses(&self, vertices: &[(bool, usize)]) -> Vec<Pose2> {
        vertices
            .iter()
            .map(|&(sub, i)| {
                if sub {
                    self.submaps[i].global
                } else {
                    self.nodes[i].global
                }
            })
            .collect()
    }

    /// Pure localization's graph: the frozen submaps that new nodes have constraints to
    /// (fixed), the kept temporary submaps and the kept new nodes; None while no constraint
    /// ties them to a frozen submap (nothing would hold them). Frozen nodes and the frozen
    /// submaps no new node reaches are left out: fixed, and tied to nothing that moves.
    fn localizing_graph(&self) -> Option<(PoseGraph, Vec<(bool, usize)>)> {
        let (fs, _) = self.frozen;
        let (ks, kn) = self.kept;
        let (ns, nn) = (self.submaps.len(), self.nodes.len());
        let live = |c: &&Constraint| c.accepted && c.node >= kn;
        let mut anchors: Vec<usize> = self
            .constraints
            .iter()
            .filter(live)
            .filter(|c| c.submap < fs)
            .map(|c| c.submap)
            .collect();
        anchors.sort_unstable();
        anchors.dedup();
        if anchors.is_empty() || kn >= nn {
            return None;
        }
        let mut vertices: Vec<(bool, usize)> = anchors.iter().map(|&s| (true, s)).collect();
        vertices.extend((ks..ns).map(|s| (true, s)));
        let first_node = vertices.len();
        vertices.extend((kn..nn).map(|n| (false, n)));
        let submap_vertex = |s: usize| -> Option<u32> {
            if s >= ks {
                Some((anchors.len() + s - ks) as u32)
            } else {
                anchors.binary_search(&s).ok().map(|i| i as u32)
            }
        };
        let node_vertex = |n: usize| (first_node + n - kn) as u32;
        let mut g = PoseGraph {
            poses: self.vertex_poses(&vertices),
            fixed: vertices.iter().map(|&(sub, i)| sub && i < fs).collect(),
            edges: Vec::new(),
        };
        for c in self.constraints.iter().filter(live) {
            let Some(from) = submap_vertex(c.submap) else {
                continue;
            };
            let (info, robust) = self.constraint_weights(c.kind);
            g.edges.push(GraphEdge {
                from,
                to: node_vertex(c.node),
                measurement: c.relative,
                information: info,
                robust,
            });
        }
        for i in kn + 1..nn {
            self.consecutive_edges(&mut g, i, node_vertex(i - 1), node_vertex(i));
        }
        Some((g, vertices))
    }

    /// A constraint's information and loss.
    fn constraint_weights(&self, kind: Kind) -> ([f64; 6], RobustKernel) {
        let p = &self.p;
        match kind {
            Kind::Intra => (
                Self::info(p.matcher_translation_weight, p.matcher_rotation_weight),
                RobustKernel::None,
            ),
            Kind::Inter => (
                Self::info(
                    p.loop_closure_translation_weight,
                    p.loop_closure_rotation_weight,
                ),
                RobustKernel::Huber(p.huber_scale),
            ),
        }
    }

    /// The local-SLAM and odometry edges from node `i − 1` (vertex `a`) to node `i` (`b`).
    fn consecutive_edges(&self, g: &mut PoseGraph, i: usize, a: u32, b: u32) {
        let p = &self.p;
        if p.local_slam_pose_translation_weight > 0.0 || p.local_slam_pose_rotation_weight > 0.0 {
            g.edges.push(GraphEdge {
                from: a,
                to: b,
                measurement: self.nodes[i - 1].local.between(&self.nodes[i].local),
                information: Self::info(
                    p.local_slam_pose_translation_weight,
                    p.local_slam_pose_rotation_weight,
                ),
                robust: RobustKernel::None,
            });
        }
        if let Some(odo) = self.nodes[i].odometry
            && (p.odometry_translation_weight > 0.0 || p.odometry_rotation_weight > 0.0)
        {
            g.edges.push(GraphEdge {
                from: a,
                to: b,
                measurement: odo,
                information: Self::info(p.odometry_translation_weight, p.odometry_rotation_weight),
                robust: RobustKernel::None,
            });
        }
    }

    /// Bytes the finished submaps' search precomputations hold now.
    fn precomputation_bytes(&self) -> usize {
        self.submaps.iter().map(Submap::precomputation_bytes).sum()
    }

    /// Frees search precomputations while they hold more than the budget: those of the
    /// submaps beyond `max_constraint_distance` of the newest node, the farthest first. A
    /// node is paired only with submaps within that distance, so these are the ones that
    /// cannot be matched until the robot comes back; the submaps within reach, which the
    /// sampler pairs again within a few nodes, are kept even over the budget (freeing them
    /// would rebuild a stack per pair where a building fits in the distance, as Intel does),
    /// and so is every submap this step's pairs match. The order depends on the poses alone, so a run
    /// is the same whatever the timing; tasks already handed out keep their own reference.
    fn keep_precomputations_within_budget(&mut self, pairs: &[(usize, usize, bool)]) {
        let mut total = self.precomputation_bytes();
        self.precomputation_peak = self.precomputation_peak.max(total);
        let budget = (self.p.precomputation_budget_mib * 1024.0 * 1024.0) as usize;
        if budget == 0 || total <= budget {
            return;
        }
        let Some(here) = self.nodes.last().map(|n| n.global) else {
            return;
        };
        let mut matched: Vec<usize> = pairs.iter().map(|&(_, s, _)| s).collect();
        matched.sort_unstable();
        matched.dedup();
        let reach = self
            .loop_closure
            .as_ref()
            .map_or(0.0, |lc| lc.params().max_constraint_distance);
        let mut far: Vec<(f64, usize)> = (0..self.submaps.len())
            .filter(|s| self.submaps[*s].search.is_some() && matched.binary_search(s).is_err())
            .map(|s| (self.submaps[s].global.between(&here).norm(), s))
            .filter(|&(d, _)| d > reach)
            .collect();
        far.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for (_, s) in far {
            if total <= budget {
                break;
            }
            let sm = &mut self.submaps[s];
            total -= sm.precomputation_bytes();
            sm.freed = sm.search.take().map(|(p, _)| Arc::downgrade(&p));
            self.precomputations_freed += 1;
        }
    }

    /// Waits for the background searches and puts their constraints where matching in place
    /// would have: after the constraints that existed when their pairs were sampled.
    fn join_constraints(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        background::release(&std::mem::take(&mut self.unreleased));
        let old = std::mem::take(&mut self.constraints);
        let mut merged = Vec::with_capacity(old.len());
        let mut taken = 0;
        for (at, batch) in std::mem::take(&mut self.pending) {
            merged.extend_from_slice(&old[taken..at]);
            taken = at;
            for m in batch.wait() {
                self.bnb_evaluations += m.evaluations;
                let Some(relative) = m.relative else {
                    continue;
                };
                self.loop_closures += 1;
                if self.p.pure_localization && m.submap < self.frozen.0 && m.node >= self.frozen.1 {
                    let t = self.nodes[m.node].stamp;
                    self.last_connection = Some(self.last_connection.map_or(t, |c| c.max(t)));
                }
                merged.push(Constraint {
                    submap: m.submap,
                    node: m.node,
                    relative,
                    kind: Kind::Inter,
                    accepted: true,
                });
            }
        }
        merged.extend_from_slice(&old[taken..]);
        self.constraints = merged;
    }

    fn info(t: f64, r: f64) -> [f64; 6] {
        [t * t, 0.0, 0.0, t * t, 0.0, r * r]
    }

    /// The graph: submaps first, then nodes, the trimmed ones left out; with each graph
    /// vertex's (is submap, index). The first submap left is fixed (Cartographer fixes the
    /// first submap it still holds), and consecutive nodes are joined only when neither was
    /// trimmed (Cartographer's optimisation problem joins consecutive node ids only).
    fn build_graph(&self) -> (PoseGraph, Vec<(bool, usize)>) {
        let (ns, nn) = (self.submaps.len(), self.nodes.len());
        let mut vertices: Vec<(bool, usize)> = (0..ns)
            .filter(|&s| !self.submaps[s].trimmed)
            .map(|s| (true, s))
            .collect();
        let live_submaps = vertices.len();
        vertices.extend(
            (0..nn)
                .filter(|&n| !self.nodes[n].trimmed)
                .map(|n| (false, n)),
        );
        // Store index → graph vertex (u32::MAX: trimmed).
        let mut submap_vertex = vec![u32::MAX; ns];
        let mut node_vertex = vec![u32::MAX; nn];
        for (v, &(sub, i)) in vertices.iter().enumerate() {
            if sub {
                submap_vertex[i] = v as u32;
            } else {
                node_vertex[i] = v as u32;
            }
        }
        // A loaded state's submaps and nodes are frozen.
        let (fs, fnodes) = self.frozen;
        let mut g = PoseGraph {
            poses: self.vertex_poses(&vertices),
            fixed: vertices
                .iter()
                .enumerate()
                .map(|(v, &(sub, i))| v == 0 || i < if sub { fs } else { fnodes })
                .collect(),
            edges: Vec::new(),
        };
        debug_assert!(live_submaps > 0 || nn == 0);
        for c in self.constraints.iter().filter(|c| c.accepted) {
            let (info, robust) = self.constraint_weights(c.kind);
            g.edges.push(GraphEdge {
                from: submap_vertex[c.submap],
                to: node_vertex[c.node],
                measurement: c.relative,
                information: info,
                robust,
            });
        }
        for i in 1..nn {
            let (a, b) = (node_vertex[i - 1], node_vertex[i]);
            if a != u32::MAX && b != u32::MAX {
                self.consecutive_edges(&mut g, i, a, b);
            }
        }
        (g, vertices)
    }

    /// Loop-closure constraints the graph uses and how many the current poses satisfy within
    /// the precision thresholds.
    pub fn loop_closure_precision(&self) -> (usize, usize) {
        let used: Vec<Pose2> = self
            .loop_closure_errors()
            .into_iter()
            .filter_map(|(accepted, e)| accepted.then_some(e))
            .collect();
        let ok = used
            .iter()
            .filter(|e| {
                e.norm() <= self.p.precision_translation
                    && normalize_angle(e.theta).abs() <= self.p.precision_rotation
            })
            .count();
        (used.len(), ok)
    }

    /// Lets `keep` decide, for every loop closure from the `from`-th on (numbered in the order
    /// found), whether the pose graph uses it, in that order. Returns how many loop closures
    /// have been found. Only the newest constraints are visited: they are at the end of the list.
    pub fn choose_loop_closures(
        &mut self,
        from: usize,
        mut keep: impl FnMut(usize) -> bool,
    ) -> usize {
        self.join_constraints();
        let total = self.loop_closures;
        let mut newest: Vec<&mut Constraint> = self
            .constraints
            .iter_mut()
            .rev()
            .filter(|c| c.kind == Kind::Inter)
            .take(total.saturating_sub(from))
            .collect();
        newest.reverse();
        for (k, c) in (from..total).zip(newest) {
            c.accepted = keep(k);
        }
        total
    }

    /// What this graph's maps hold, as the addresses of its submaps' allocated tiles and of
    /// its finished submaps' precomputation stacks with their sizes. Addresses rather than a
    /// byte count, so that a caller holding many graphs that share tiles and stacks (the
    /// particles of `particle_submap_graphs`, copied on resampling) counts each once.
    pub fn memory_parts(&self, tiles: &mut Vec<usize>, stacks: &mut Vec<(usize, usize)>) {
        for s in &self.submaps {
            tiles.extend(
                s.grid
                    .view()
                    .tiles()
                    .iter()
                    .filter(|t| !t.is_null())
                    .map(|t| t.as_ptr() as usize),
            );
            if let Some((prepared, _)) = &s.search {
                stacks.push((Arc::as_ptr(prepared) as usize, prepared.bytes()));
            }
        }
    }

    /// Submaps that receive scans now.
    pub fn active_submaps(&self) -> usize {
        self.active.len()
    }

    /// Every loop-closure constraint, in the order found: whether the graph uses it, and how
    /// far the current global poses are from it (measurement⁻¹ ⊕ current relative pose).
    /// Searches still running are waited for; they come last, being the newest.
    pub fn loop_closure_errors(&self) -> Vec<(bool, Pose2)> {
        let error = |submap: usize, node: usize, relative: &Pose2| {
            let now = self.submaps[submap]
                .global
                .between(&self.nodes[node].global);
            relative.between(&now)
        };
        let settled = self
            .constraints
            .iter()
            .filter(|c| c.kind == Kind::Inter)
            .map(|c| (c.accepted, error(c.submap, c.node, &c.relative)));
        let running = self
            .pending
            .iter()
            .flat_map(|(_, b)| b.wait())
            .filter_map(|m| Some((true, error(m.submap, m.node, &m.relative?))));
        settled.chain(running).collect()
    }

    /// Number of nodes and submaps.
    pub fn counts(&self) -> (usize, usize) {
        (self.nodes.len(), self.submaps.len())
    }

    /// Global poses of the nodes.
    pub fn node_poses(&self) -> Vec<Pose2> {
        self.nodes.iter().map(|n| n.global).collect()
    }

    /// Composes the submaps at their global poses: per map cell, the sum of the submaps'
    /// log-odds (p against 0.5), sampled at the nearest submap cell.
    fn compose(&self, upto: usize) -> TiledGrid {
        let defaults = self.defaults();
        let res = self.p.resolution;
        let mut out = TiledGrid::new(res, defaults.clone());
        // Log-odds sums and observation counts per output cell, over a dense box.
        let mut boxes = Vec::new();
        let mut boxed: Vec<&Submap> = Vec::new();
        for s in &self.submaps[..upto] {
            let v = s.grid.view();
            let Some((x0, y0, x1, y1)) = v.written_bounds() else {
                continue;
            };
            let t = s.global.compose(&s.local.inverse());
            let corners = [(x0, y0), (x1, y0), (x0, y1), (x1, y1)].map(|(ix, iy)| {
                let (x, y) = t.transform_point(ix as f64 * res, iy as f64 * res);
                ((x / res).floor() as i32, (y / res).floor() as i32)
            });
            let bx0 = corners
                .iter()
                .map(|c| c.0)
                .min()
                .expect("4")
                .saturating_sub(1);
            let by0 = corners
                .iter()
                .map(|c| c.1)
                .min()
                .expect("4")
                .saturating_sub(1);
            let bx1 = corners
                .iter()
                .map(|c| c.0)
                .max()
                .expect("4")
                .saturating_add(2);
            let by1 = corners
                .iter()
                .map(|c| c.1)
                .max()
                .expect("4")
                .saturating_add(2);
            boxes.push((bx0, by0, bx1, by1));
            boxed.push(s);
        }
        let Some(&first) = boxes.first() else {
            return out;
        };
        let (mut gx0, mut gy0, mut gx1, mut gy1) = first;
        for &(a, b, c, d) in &boxes {
            (gx0, gy0, gx1, gy1) = (gx0.min(a), gy0.min(b), gx1.max(c), gy1.max(d));
        }
        // The output grid holds at most MAX_TABLE_TILES tiles a side: compose no wider a box
        // (around the first submap) than it can hold, so submaps scattered by a far or
        // diverged pose cannot make the composition unbounded.
        let max = slam_core::grid::MAX_TABLE_TILES * slam_core::grid::TILE_SIDE;
        let window = |lo: i32, hi: i32, at: i32| {
            if hi as i64 - lo as i64 <= max as i64 {
                (lo, hi)
            } else {
                let a = (at as i64 - max as i64 / 2).clamp(lo as i64, hi as i64 - max as i64);
                (a as i32, a as i32 + max)
            }
        };
        (gx0, gx1) = window(gx0, gx1, first.0);
        (gy0, gy1) = window(gy0, gy1, first.1);
        // Tile by tile, each tile from the submaps whose box reaches it, in submap order: every
        // cell sums the same log-odds in the same order as over one dense box, without a box
        // of the whole map in memory (on a 1.75-km loop that box was over 40 M cells).
        use slam_core::grid::{TILE_CELLS, TILE_SHIFT, TILE_SIDE};
        let (tx0, ty0) = (gx0 >> TILE_SHIFT, gy0 >> TILE_SHIFT);
        let (tx1, ty1) = ((gx1 - 1) >> TILE_SHIFT, (gy1 - 1) >> TILE_SHIFT);
        let tiles_w = (tx1 - tx0 + 1) as usize;
        let mut reach: Vec<Vec<u32>> = vec![Vec::new(); tiles_w * (ty1 - ty0 + 1) as usize];
        for (i, &(bx0, by0, bx1, by1)) in boxes.iter().enumerate() {
            let (x0, y0, x1, y1) = (bx0.max(gx0), by0.max(gy0), bx1.min(gx1), by1.min(gy1));
            if x0 >= x1 || y0 >= y1 {
                continue;
            }
            for ty in y0 >> TILE_SHIFT..=(y1 - 1) >> TILE_SHIFT {
                for tx in x0 >> TILE_SHIFT..=(x1 - 1) >> TILE_SHIFT {
                    reach[(ty - ty0) as usize * tiles_w + (tx - tx0) as usize].push(i as u32);
                }
            }
        }
        let n_layers = defaults.len();
        let default0 = defaults[0];
        let composed: Vec<(TileKey, Vec<bool>, Vec<f32>)> = reach
            .par_iter()
            .enumerate()
            .filter_map(|(t, submaps)| {
                let key = TileKey {
                    tx: tx0 + (t % tiles_w) as i32,
                    ty: ty0 + (t / tiles_w) as i32,
                };
                let (cx0, cy0) = (key.tx * TILE_SIDE, key.ty * TILE_SIDE);
                let mut logodds = [0.0f32; TILE_CELLS];
                let mut seen = vec![false; TILE_CELLS];
                let mut cells = vec![0.0f32; TILE_CELLS * n_layers];
                for &i in submaps {
                    let (s, (bx0, by0, bx1, by1)) = (boxed[i as usize], boxes[i as usize]);
                    let v = s.grid.view();
                    let inv = s.global.compose(&s.local.inverse()).inverse();
                    let (x0, x1) = (bx0.max(gx0).max(cx0), bx1.min(gx1).min(cx0 + TILE_SIDE));
                    let (y0, y1) = (by0.max(gy0).max(cy0), by1.min(gy1).min(cy0 + TILE_SIDE));
                    for iy in y0..y1 {
                        for ix in x0..x1 {
                            let (x, y) = ((ix as f64 + 0.5) * res, (iy as f64 + 0.5) * res);
                            let (lx, ly) = inv.transform_point(x, y);
                            let (cx, cy) = v.world_to_cell(lx, ly);
                            let Some(cell) = v.cell(cx, cy) else {
                                continue;
                            };
                            if cell[0] == default0 {
                                continue;
                            }
                            let k = ((iy - cy0) * TILE_SIDE + (ix - cx0)) as usize;
                            let p = cell[0].clamp(1e-3, 1.0 - 1e-3);
                            logodds[k] += (p / (1.0 - p)).ln();
                            seen[k] = true;
                            cells[k * n_layers..(k + 1) * n_layers].copy_from_slice(cell);
                        }
                    }
                }
                if !seen.contains(&true) {
                    return None;
                }
                for k in 0..TILE_CELLS {
                    if seen[k] {
                        let o = logodds[k].exp();
                        cells[k * n_layers] = o / (1.0 + o);
                    }
                }
                Some((key, seen, cells))
            })
            .collect();
        let mut keys: Vec<TileKey> = composed.iter().map(|(k, _, _)| *k).collect();
        keys.sort_unstable();
        {
            let mut view = out.view_mut(&keys);
            for (key, seen, cells) in &composed {
                for (k, _) in seen.iter().enumerate().filter(|(_, s)| **s) {
                    let ix = key.tx * TILE_SIDE + k as i32 % TILE_SIDE;
                    let iy = key.ty * TILE_SIDE + k as i32 / TILE_SIDE;
                    if let Some(cell) = view.cell_mut(ix, iy) {
                        cell.copy_from_slice(&cells[k * n_layers..(k + 1) * n_layers]);
                    }
                }
            }
        }
        out
    }
}

const SUBMAP_STATE_TAG: &str = "submap_graph";
const SUBMAP_STATE_VERSION: u32 = 1;

/// What `save_state` writes (store format [`SUBMAP_STATE_VERSION`]).
#[derive(serde::Serialize, serde::Deserialize)]
struct GraphState {
    resolution: f64,
    submaps: Vec<SubmapState>,
    nodes: Vec<NodeState>,
    constraints: Vec<ConstraintState>,
    scans: Vec<ScanState>,
    trajectory_starts: Vec<usize>,
    pose: Pose2,
    odometry_since_node: Option<Pose2>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct SubmapState {
    local: Pose2,
    global: Pose2,
    grid: GridState,
    num_range_data: u32,
    nodes: Vec<usize>,
    sampler: (u64, u64),
}

#[derive(serde::Serialize, serde::Deserialize)]
struct NodeState {
    local: Pose2,
    global: Pose2,
    points: Vec<CloudPoint>,
    odometry: Option<Pose2>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ConstraintState {
    submap: usize,
    node: usize,
    relative: Pose2,
    loop_closure: bool,
    accepted: bool,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ScanState {
    scan_index: u64,
    stamp: f64,
    local: Pose2,
    node: usize,
}

impl SubmapGraphStore {
    fn to_state(&self) -> GraphState {
        GraphState {
            resolution: self.p.resolution,
            submaps: self
                .submaps
                .iter()
                .map(|s| SubmapState {
                    local: s.local,
                    global: s.global,
                    grid: s.grid.to_state(),
                    num_range_data: s.num_range_data,
                    nodes: s.nodes.clone(),
                    sampler: (s.sampler.pulses, s.sampler.samples),
                })
                .collect(),
            nodes: self
                .nodes
                .iter()
                .map(|n| NodeState {
                    local: n.local,
                    global: n.global,
                    points: n.points.to_vec(),
                    odometry: n.odometry,
                })
                .collect(),
            constraints: self
                .constraints
                .iter()
                .map(|c| ConstraintState {
                    submap: c.submap,
                    node: c.node,
                    relative: c.relative,
                    loop_closure: c.kind == Kind::Inter,
                    accepted: c.accepted,
                })
                .collect(),
            scans: self
                .scans
                .iter()
                .map(|r| ScanState {
                    scan_index: r.scan_index,
                    stamp: r.stamp,
                    local: r.local,
                    node: r.node,
                })
                .collect(),
            // A trajectory begun by a load but given no node yet is not one.
            trajectory_starts: self
                .trajectory_starts
                .iter()
                .copied()
                .filter(|&n| n < self.nodes.len())
                .collect(),
            pose: self.pose,
            odometry_since_node: self.odometry_since_node,
        }
    }

    /// Takes a saved state as frozen trajectories; the next scan starts a new one.
    fn take_state(&mut self, st: GraphState) -> Result<()> {
        let Some(layout) = self.layout.clone() else {
            return Err(SlamError::new(
                "the submap_graph store was given a state before init",
            ));
        };
        let err = |m: String| Err(SlamError::new(format!("the saved submap graph: {m}")));
        if st.resolution != self.p.resolution {
            return err(format!(
                "{} m cells; this store's resolution is {} m",
                st.resolution, self.p.resolution
            ));
        }
        let (ns, nn) = (st.submaps.len(), st.nodes.len());
        let poses = st
            .submaps
            .iter()
            .flat_map(|s| [s.local, s.global])
            .chain(st.nodes.iter().flat_map(|n| [n.local, n.global]))
            .chain(st.scans.iter().map(|r| r.local))
            .chain([st.pose]);
        if poses.into_iter().any(|p| !p.is_finite()) {
            return err("a pose is not finite".into());
        }
        let mut submaps = Vec::with_capacity(ns);
        for (i, s) in st.submaps.into_iter().enumerate() {
            if s.grid.defaults != layout.defaults {
                return err(format!(
                    "submap {i}'s cells hold the layers {:?} (defaults), this pipeline's cell model {:?}",
                    s.grid.defaults, layout.defaults
                ));
            }
            if s.nodes.iter().any(|&n| n >= nn) {
                return err(format!("submap {i} names a node beyond the {nn} saved"));
            }
            let trimmed = s.nodes.is_empty();
            let grid = TiledGrid::from_state(&s.grid)
                .map_err(|e| SlamError::new(format!("the saved submap {i}: {e}")))?;
            submaps.push(Submap {
                local: s.local,
                global: s.global,
                grid,
                num_range_data: s.num_range_data,
                finished: true,
                nodes: s.nodes,
                search: None,
                freed: None,
                sampler: FixedRatioSampler {
                    pulses: s.sampler.0,
                    samples: s.sampler.1,
                },
                // A submap holds a node from its creation until it is trimmed.
                trimmed,
            });
        }
        if let Some(c) = st
            .constraints
            .iter()
            .find(|c| c.submap >= ns || c.node >= nn)
        {
            return err(format!(
                "a constraint joins submap {} and node {} of {ns} submaps and {nn} nodes",
                c.submap, c.node
            ));
        }
        if let Some(r) = st.scans.iter().find(|r| r.node >= nn) {
            return err(format!(
                "scan {} hangs from node {} of {nn}",
                r.scan_index, r.node
            ));
        }
        if st.trajectory_starts.iter().any(|&n| n >= nn) || (nn > 0 && st.scans.is_empty()) {
            return err("its trajectories do not fit its nodes".into());
        }
        self.submaps = submaps;
        self.active.clear();
        self.nodes = st
            .nodes
            .into_iter()
            .map(|n| Node {
                local: n.local,
                global: n.global,
                points: Arc::new(n.points),
                odometry: n.odometry,
                stamp: 0.0,
                trimmed: false,
            })
            .collect();
        self.constraints = st
            .constraints
            .into_iter()
            .map(|c| Constraint {
                submap: c.submap,
                node: c.node,
                relative: c.relative,
                kind: if c.loop_closure {
                    Kind::Inter
                } else {
                    Kind::Intra
                },
                accepted: c.accepted,
            })
            .collect();
        self.loop_closures = self
            .constraints
            .iter()
            .filter(|c| c.kind == Kind::Inter)
            .count();
        // Every node holds an intra-submap constraint from its insertion until it is trimmed.
        let mut held = vec![false; nn];
        for c in self.constraints.iter().filter(|c| c.kind == Kind::Intra) {
            held[c.node] = true;
        }
        for (n, held) in self.nodes.iter_mut().zip(held) {
            n.trimmed = !held;
        }
        self.scans = st
            .scans
            .into_iter()
            .map(|r| ScanRecord {
                scan_index: r.scan_index,
                stamp: r.stamp,
                local: r.local,
                node: r.node,
            })
            .collect();
        self.first_scan = self.scans.len();
        self.trajectory_starts = st.trajectory_starts;
        self.trajectory_starts.push(nn);
        self.frozen = (ns, nn);
        self.pose = st.pose;
        self.odometry_since_node = st.odometry_since_node;
        // The new trajectory's first scan is its first node.
        self.last_node = None;
        self.loaded = true;
        self.kept = (ns, nn);
        if self.p.pure_localization {
            // The new trajectory's local frame is the loaded one's; a start given in the map
            // frame is placed through the newest frozen submap's local-to-global transform.
            // Unknown, it starts anywhere (the saved last pose) unconnected, and the global
            // search places it.
            if !self.p.initial_pose.trim().is_empty() {
                let start = parse_pose(&self.p.initial_pose)?;
                self.pose = self.local_to_global().inverse().compose(&start);
                self.start_known = true;
            }
            if ns == 0 {
                return err("it holds no submap to localize in".into());
            }
        }
        Ok(())
    }
}

impl MapStore for SubmapGraphStore {
    fn init(&mut self, layout: &CellLayout, start: &Pose2) -> Result<()> {
        if layout.defaults.is_empty() || layout.defaults.len() != layout.names.len() {
            return Err(SlamError::new(format!(
                "cell layout needs one default per layer and at least the occupancy layer (names {:?}, defaults {:?})",
                layout.names, layout.defaults
            )));
        }
        if !start.is_finite() {
            return Err(SlamError::new(format!(
                "start pose is not finite: {start:?}"
            )));
        }
        let p = self.p.clone();
        let loop_closure = self.loop_closure.take();
        *self = SubmapGraphStore::new(p);
        self.loop_closure = loop_closure;
        self.layout = Some(layout.clone());
        self.pose = *start;
        Ok(())
    }

    fn hypotheses(&self) -> usize {
        1
    }

    fn pose(&self, _hypothesis: usize) -> Pose2 {
        self.pose
    }

    fn map_pose(&self, _hypothesis: usize) -> Pose2 {
        self.local_to_global().compose(&self.pose)
    }

    fn resolution(&self) -> f64 {
        self.p.resolution
    }

    fn matching_grid(&self, hypothesis: usize) -> Option<GridView<'_>> {
        if hypothesis != 0 {
            return None;
        }
        let &front = self.active.first()?;
        let s = &self.submaps[front];
        (s.num_range_data > 0).then(|| s.grid.view())
    }

    fn observe(&mut self, step: &StepInfo, observation: &Observation<'_>) -> Result<()> {
        // Only the returns a node cloud can use, copied: the scan is not kept past the call.
        let (lo, hi) = self.loop_closure.as_ref().map_or((0.0, -1.0), |lc| {
            (lc.params().min_range, lc.params().max_range)
        });
        let scan = &observation.scan;
        let returns: Vec<Point> = scan
            .hits()
            .filter(|b| (b.range as f64) >= lo && (b.range as f64) <= hi)
            .map(|b| {
                let (x, y) = scan.end_point(b);
                (x as f64, y as f64)
            })
            .collect();
        self.observed = Some((step.step, returns, observation.motion));
        Ok(())
    }

    fn update(&mut self, step: &StepInfo, updates: &[HypothesisUpdate]) -> Result<()> {
        if self.layout.is_none() {
            return Err(SlamError::new(
                "the submap_graph store was updated before init",
            ));
        }
        if self.p.pure_localization && !self.loaded {
            return Err(SlamError::new(
                "pure_localization localizes in a saved submap graph: give it one (slam localize --state FILE, or slam run --continue FILE)",
            ));
        }
        let [u] = updates else {
            return Err(SlamError::new(format!(
                "the submap_graph store takes one update per step, got {}",
                updates.len()
            )));
        };
        if !u.pose.is_finite() || !u.predicted.is_finite() {
            return Err(SlamError::new(format!(
                "step {}: pose is not finite: {:?}",
                step.step, u.pose
            )));
        }
        // What observe was told of this step: the odometry since the last processed scan and
        // the scan's returns. A step updated unobserved has neither.
        let observed = self.observed.take().filter(|(s, ..)| *s == step.step);
        if !self.scans.is_empty() {
            self.odometry_since_node = match &observed {
                Some((_, _, m)) if m.has_odometry => {
                    self.odometry_since_node.map(|o| o.compose(&m.odometry))
                }
                _ => None,
            };
        }
        self.pose = u.pose;
        self.new_node = false;
        self.newly_finished = None;
        if !self.is_similar(step.stamp, &u.pose) {
            self.add_node(step.stamp, observed.as_ref().map(|(_, r, _)| r.as_slice()));
        }
        self.scans.push(ScanRecord {
            scan_index: step.scan_index,
            stamp: step.stamp,
            local: u.pose,
            node: self.nodes.len() - 1,
        });
        Ok(())
    }

    fn insertion_targets(
        &mut self,
        footprints: &[Vec<TileKey>],
    ) -> Result<Vec<InsertionTarget<'_>>> {
        let [fp] = footprints else {
            return Err(SlamError::new(format!(
                "the submap_graph store takes one footprint, got {}",
                footprints.len()
            )));
        };
        if !self.new_node {
            return Ok(Vec::new());
        }
        let pose = self.pose;
        let mut targets = Vec::new();
        let active = self.active.clone();
        for (i, s) in self.submaps.iter_mut().enumerate() {
            if active.contains(&i) {
                targets.push(InsertionTarget {
                    hypothesis: 0,
                    pose,
                    quality: 1.0,
                    grid: s.grid.view_mut(fp),
                });
            }
        }
        Ok(targets)
    }

    fn end_step(&mut self, _step: &StepInfo) -> Result<()> {
        if !self.new_node {
            return Ok(());
        }
        let pairs = self.sample_pairs();
        self.compute_constraints(&pairs)?;
        self.nodes_since_optimization += 1;
        let every = self.p.optimize_every_n_nodes;
        if every > 0 && self.nodes_since_optimization >= every {
            self.want_graph = true;
        }
        Ok(())
    }

    fn pose_graph(&mut self) -> Option<PoseGraph> {
        if !self.want_graph || self.nodes.is_empty() {
            return None;
        }
        self.join_constraints();
        self.want_graph = false;
        self.nodes_since_optimization = 0;
        if self.localizing() {
            // Cartographer trims after each optimisation; trimming before building the next
            // graph leaves the same submaps in it.
            self.trim();
            let (g, vertices) = self.localizing_graph()?;
            self.graph_vertices = Some(vertices);
            return Some(g);
        }
        let (g, vertices) = self.build_graph();
        self.graph_vertices = Some(vertices);
        Some(g)
    }

    fn apply_optimization(&mut self, report: &OptimizeReport) -> Result<()> {
        let Some(vertices) = self.graph_vertices.take() else {
            return Err(SlamError::new(
                "apply_optimization without a pose graph handed out",
            ));
        };
        if report.poses.len() != vertices.len() {
            return Err(SlamError::new(format!(
                "the optimiser returned {} poses for a graph of {}",
                report.poses.len(),
                vertices.len()
            )));
        }
        if let Some(bad) = report.poses.iter().find(|p| !p.is_finite()) {
            return Err(SlamError::new(format!(
                "the optimiser returned a non-finite pose {bad:?}"
            )));
        }
        let (fs, fnodes) = self.frozen;
        for (&(sub, i), p) in vertices.iter().zip(&report.poses) {
            // Frozen poses are constants of the problem, whatever the optimiser says.
            match (sub, i < if sub { fs } else { fnodes }) {
                (_, true) => {}
                (true, false) => self.submaps[i].global = *p,
                (false, false) => self.nodes[i].global = *p,
            }
        }
        self.optimizations += 1;
        // Cartographer runs its trimmers after each optimisation.
        if !self.localizing() {
            self.trim_overlapping();
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<()> {
        self.join_constraints();
        self.want_graph = !self.nodes.is_empty();
        // No submap is matched after the end of input: the branch-and-bound stacks are freed
        // before the map is composed and rasterised (on a large map they are a third of the
        // store). A store loaded again (`--continue`) builds them anew, as after a budget free.
        self.held_at_finish = Some((self.precomputation_bytes(), self.memory_bytes()));
        for sm in &mut self.submaps {
            sm.search = None;
            sm.freed = None;
        }
        for f in &mut self.full_searches {
            *f = None;
        }
        Ok(())
    }

    fn trajectory(&self, hypothesis: usize) -> Vec<TrajectoryPoint> {
        if hypothesis != 0 {
            return Vec::new();
        }
        self.scans[self.first_scan..]
            .iter()
            .map(|r| {
                let n = &self.nodes[r.node];
                TrajectoryPoint {
                    scan_index: r.scan_index,
                    stamp: r.stamp,
                    pose: n.global.compose(&n.local.between(&r.local)),
                }
            })
            .collect()
    }

    fn output_grid(&mut self, _hypothesis: usize) -> GridView<'_> {
        // Pure localization changes no map: its output is the frozen submaps'.
        let upto = if self.localizing() {
            self.frozen.0
        } else {
            self.submaps.len()
        };
        let g = self.compose(upto);
        self.output.insert(g).view()
    }

    fn save_state(&self) -> Result<Vec<u8>> {
        if self.localizing() {
            return Err(SlamError::new(
                "a pure-localization run changes no map: its state is the one it loaded",
            ));
        }
        if !self.pending.is_empty() {
            return Err(SlamError::new(
                "the submap_graph store saves its state after finish, once its constraint searches are joined",
            ));
        }
        slam_state::encode_store(SUBMAP_STATE_TAG, SUBMAP_STATE_VERSION, &self.to_state())
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<()> {
        let state: GraphState =
            slam_state::decode_store(SUBMAP_STATE_TAG, SUBMAP_STATE_VERSION, bytes)?;
        self.take_state(state)
    }

    fn final_pose_graph(&self, hypothesis: usize) -> Option<PoseGraph> {
        (hypothesis == 0 && !self.nodes.is_empty()).then(|| self.build_graph().0)
    }

    fn attach_loop_closure(&mut self, loop_closure: Arc<LoopClosure>) -> Result<()> {
        self.loop_closure = Some(loop_closure);
        Ok(())
    }

    fn stats(&self) -> Vec<(String, f64)> {
        let (n, ok) = self.loop_closure_precision();
        let bnb_evaluations = self.bnb_evaluations
            + self
                .pending
                .iter()
                .flat_map(|(_, b)| b.wait())
                .map(|m| m.evaluations)
                .sum::<u64>();
        let (stack_bytes, memory_bytes) = self
            .held_at_finish
            .unwrap_or_else(|| (self.precomputation_bytes(), self.memory_bytes()));
        let intra = self
            .constraints
            .iter()
            .filter(|c| c.kind == Kind::Intra)
            .count();
        let mut out = vec![
            ("nodes".into(), self.nodes.len() as f64),
            ("submaps".into(), self.submaps.len() as f64),
            ("intra_submap_constraints".into(), intra as f64),
            ("loop_closure_constraints".into(), n as f64),
            ("loop_closure_true_positives".into(), ok as f64),
            ("candidate_pairs_matched".into(), self.pairs_matched as f64),
            (
                "loop_closure_search_evaluations".into(),
                bnb_evaluations as f64,
            ),
            ("precomputation_bytes".into(), stack_bytes as f64),
            (
                "precomputation_bytes_peak".into(),
                self.precomputation_peak.max(stack_bytes) as f64,
            ),
            (
                "precomputations_built".into(),
                self.precomputations_built as f64,
            ),
            (
                "precomputations_freed".into(),
                self.precomputations_freed as f64,
            ),
            ("optimizations".into(), self.optimizations as f64),
            ("memory_bytes".into(), memory_bytes as f64),
        ];
        if self.p.fresh_submaps_count > 0 && !self.localizing() {
            out.extend([
                ("submaps_trimmed".into(), self.submaps_trimmed as f64),
                ("nodes_trimmed".into(), self.nodes_trimmed as f64),
                (
                    "constraints_trimmed".into(),
                    self.constraints_trimmed as f64,
                ),
            ]);
        }
        if n > 0 {
            out.push(("loop_closure_precision".into(), ok as f64 / n as f64));
        }
        if self.localizing() {
            let fs = self.frozen.0;
            let to_frozen = self
                .constraints
                .iter()
                .filter(|c| c.kind == Kind::Inter && c.submap < fs && c.node >= self.frozen.1)
                .count();
            out.extend([
                ("global_searches".into(), self.global_searches as f64),
                ("submaps_trimmed".into(), self.submaps_trimmed as f64),
                ("constraints_to_frozen_kept".into(), to_frozen as f64),
                (
                    "connected".into(),
                    f64::from(u8::from(self.last_connection.is_some())),
                ),
            ]);
        }
        out
    }
}

#[cfg(test)]
mod tests;
