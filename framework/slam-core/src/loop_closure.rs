//! The loop-closure role: the constraint search a store runs between its nodes and finished
//! maps, made of scan matcher stages the pipeline names (`[loop_closure]` and its
//! `[[loop_closure.steps]]`).
//!
//! The host builds every step from the registry, built in or from a plugin library, as any
//! scan matcher stage, and hands the role to the map stores that declare `closes_loops`
//! ([`MapStore::attach_loop_closure`](crate::stages::MapStore::attach_loop_closure)). A store
//! keeps the pairs, the samplers and the pose graph; every match of a pair goes through
//! [`LoopClosure::match_cloud`]:
//!
//! 1. step 0, the **search**, matches the node's cloud from the pose the store's global poses
//!    give (`match_cloud`, against what it [`prepare`](LoopClosure::prepare)d for that map);
//! 2. the **gate**: the pair becomes a constraint only if the search scores above
//!    `min_score` (Cartographer's `constraint_builder.min_score`, on the search's scale);
//! 3. every later step **refines**, from the pose the step before returned as its guess
//!    (Cartographer anchors the constraint builder's least squares at the search's pose).
//!
//! Each step prepares every finished map once ([`ScanMatcher::prepare`]), so a search whose
//! precomputation is costly (branch and bound's multi-resolution stack) builds it per map, not
//! per pair. The steps are called from the store's background threads at once: a matcher is
//! `Sync`, and a match depends only on its inputs, so the outcome does not depend on threads.

use std::panic::{AssertUnwindSafe, catch_unwind};

use crate::grid::GridView;
use crate::stages::{CloudPoint, MatchContext, MatchResult, PreparedMap, ScanMatcher};
use crate::{Pose2, Result, SlamError};

crate::params! {
    /// `[loop_closure]`'s own keys (Cartographer's `constraint_builder` and the
    /// `loop_closure_adaptive_voxel_filter` of its trajectory builder); its matchers are the
    /// `[[loop_closure.steps]]` tables.
    pub struct LoopClosureParams {
        /// Share of the candidate pairs of each finished submap that are matched; 0 searches
        /// none. Default 0.3: `constraint_builder.sampling_ratio`.
        sampling_ratio: f64 = 0.3, range(0.0, 1.0);
        /// Pairs whose poses lie farther apart are not matched, metres. Default 15:
        /// `constraint_builder.max_constraint_distance`.
        max_constraint_distance: f64 = 15.0, range(0.0, 1e6);
        /// A pair becomes a constraint only if the search (step 0) scores above this, on the
        /// search's own scale. Default 0.55: `constraint_builder.min_score`.
        min_score: f64 = 0.55, range(0.0, 1e6);
        /// Node cloud: returns closer than this are dropped, metres. Default 0:
        /// `trajectory_builder_2d.min_range`.
        min_range: f64 = 0.0, range(0.0, 100.0);
        /// Node cloud: returns farther than this are dropped, metres. Default 30:
        /// `trajectory_builder_2d.max_range` (beyond it Cartographer inserts misses, not hits).
        max_range: f64 = 30.0, range(0.1, 1000.0);
        /// Node cloud: voxel edge of the first filter, metres. Default 0.025:
        /// `trajectory_builder_2d.voxel_filter_size`.
        voxel_filter_size: f64 = 0.025, range(0.0, 1.0);
        /// Node cloud, adaptive voxel filter: largest edge, metres. Default 0.9:
        /// `loop_closure_adaptive_voxel_filter.max_length`.
        adaptive_max_length: f64 = 0.9, range(0.0, 10.0);
        /// Node cloud, adaptive voxel filter: points to keep at least. Default 100.
        adaptive_min_num_points: u32 = 100, range(1, 100000);
        /// Node cloud, adaptive voxel filter: points farther are dropped, metres. Default 50.
        adaptive_max_range: f64 = 50.0, range(0.1, 1000.0);
    }
}

/// What every step of a loop closure precomputed over one finished map, in step order.
#[derive(Debug, Default)]
pub struct PreparedMaps(Vec<Option<PreparedMap>>);

impl PreparedMaps {
    /// Bytes the precomputations hold.
    pub fn bytes(&self) -> usize {
        self.0.iter().flatten().map(PreparedMap::bytes).sum()
    }
}

/// The outcome of matching one pair.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopMatch {
    /// The node's pose in the map's frame after the last step, when the search passed the gate.
    pub pose: Option<Pose2>,
    /// The search's score (step 0), gated or not.
    pub score: f64,
    /// Poses the search scored (step 0's evaluations).
    pub evaluations: u64,
}

/// The loop-closure role: its keys and its steps, each a scan matcher with its plugin's name.
pub struct LoopClosure {
    params: LoopClosureParams,
    steps: Vec<(String, Box<dyn ScanMatcher>)>,
}

impl std::fmt::Debug for LoopClosure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "LoopClosure {:?} {:?}", self.step_names(), self.params)
    }
}

impl LoopClosure {
    /// A search (the first step) and its refinements (the others), in order.
    pub fn new(
        params: LoopClosureParams,
        steps: Vec<(String, Box<dyn ScanMatcher>)>,
    ) -> Result<Self> {
        if steps.is_empty() {
            return Err(SlamError::new(
                "a loop closure needs at least one step: its search",
            ));
        }
        Ok(LoopClosure { params, steps })
    }

    pub fn params(&self) -> &LoopClosureParams {
        &self.params
    }

    /// The plugin name of each step, in order.
    pub fn step_names(&self) -> Vec<&str> {
        self.steps.iter().map(|(n, _)| n.as_str()).collect()
    }

    /// Step `i`'s plugin name and matcher; what a host hands through the plugin ABI to a
    /// store loaded from a library, which builds its own `LoopClosure` from them.
    pub fn step(&self, i: usize) -> Option<(&str, &dyn ScanMatcher)> {
        self.steps.get(i).map(|(n, m)| (n.as_str(), &**m))
    }

    /// How many steps: the search and its refinements.
    pub fn steps(&self) -> usize {
        self.steps.len()
    }

    /// Runs `f` on step `i`, an error or panic named after the step.
    fn run_step<T>(&self, i: usize, f: impl FnOnce(&dyn ScanMatcher) -> Result<T>) -> Result<T> {
        let (name, m) = &self.steps[i];
        match catch_unwind(AssertUnwindSafe(|| f(&**m))) {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(e)) => Err(SlamError::new(format!(
                "loop closure steps.{i} (`{name}`): {e}"
            ))),
            Err(p) => Err(SlamError::new(format!(
                "loop closure steps.{i} (`{name}`) panicked: {}",
                crate::error::panic_message(&*p)
            ))),
        }
    }

    /// Every step's precomputation over a finished map, made once per map.
    pub fn prepare(&self, map: &GridView<'_>) -> Result<PreparedMaps> {
        (0..self.steps.len())
            .map(|i| self.run_step(i, |m| m.prepare(map)))
            .collect::<Result<Vec<_>>>()
            .map(PreparedMaps)
    }

    /// Matches a node's cloud against a finished map from `initial` (the node's pose in the
    /// map's frame as the store's poses have it): the search, the gate, the refinements. A
    /// pair that fails the gate has no pose. `ctx` names the pair (the store's node and
    /// submap), for matchers that draw.
    pub fn match_cloud(
        &self,
        cloud: &[CloudPoint],
        map: &GridView<'_>,
        prepared: &PreparedMaps,
        initial: &Pose2,
        ctx: &MatchContext,
    ) -> Result<LoopMatch> {
        if prepared.0.len() != self.steps.len() {
            return Err(SlamError::new(format!(
                "a map prepared for {} loop-closure steps was matched by {}",
                prepared.0.len(),
                self.steps.len()
            )));
        }
        let mut pose = *initial;
        let mut search: Option<MatchResult> = None;
        for i in 0..self.steps.len() {
            let r = self.run_step(i, |m| {
                m.match_cloud(cloud, map, prepared.0[i].as_ref(), &pose, ctx)
            })?;
            if !r.pose.is_finite() {
                return Err(SlamError::new(format!(
                    "loop closure steps.{i} (`{}`) returned a non-finite pose {:?}",
                    self.steps[i].0, r.pose
                )));
            }
            if i == 0 {
                search = Some(r);
                if r.score <= self.params.min_score {
                    break;
                }
            }
            pose = r.pose;
        }
        let search = search.expect("a loop closure has a search step");
        Ok(LoopMatch {
            pose: (search.score > self.params.min_score).then_some(pose),
            score: search.score,
            evaluations: search.evaluations as u64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ScanView;
    use crate::grid::TiledGrid;

    /// Moves the guess by `by` and scores `score`, counting its preparations.
    struct Shift {
        by: Pose2,
        score: f64,
        prepared: std::sync::atomic::AtomicUsize,
    }

    impl ScanMatcher for Shift {
        fn match_scan(
            &self,
            _: &ScanView<'_>,
            _: &GridView<'_>,
            guess: &Pose2,
            _: &MatchContext,
        ) -> Result<MatchResult> {
            Ok(MatchResult {
                pose: guess.compose(&self.by),
                score: self.score,
                initial_score: 0.0,
                log_likelihood: 0.0,
                evaluations: 7,
            })
        }

        fn prepare(&self, _: &GridView<'_>) -> Result<Option<PreparedMap>> {
            self.prepared
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            Ok(Some(PreparedMap::new(0u8, 3)))
        }
    }

    fn shift(dx: f64, score: f64) -> Box<Shift> {
        Box::new(Shift {
            by: Pose2::new(dx, 0.0, 0.0),
            score,
            prepared: Default::default(),
        })
    }

    const CTX: MatchContext = MatchContext {
        step: 0,
        hypothesis: 0,
    };

    #[test]
    fn the_search_is_gated_and_refined_from_its_pose() {
        let grid = TiledGrid::new(0.05, vec![0.5]);
        let cloud = [CloudPoint { x: 1.0, y: 0.0 }];
        let lc = |search_score| {
            LoopClosure::new(
                LoopClosureParams::default(),
                vec![
                    (
                        "search".into(),
                        shift(1.0, search_score) as Box<dyn ScanMatcher>,
                    ),
                    ("refine".into(), shift(0.25, 0.1)),
                ],
            )
            .unwrap()
        };
        let passes = lc(0.6);
        let prepared = passes.prepare(&grid.view()).unwrap();
        assert_eq!(prepared.bytes(), 6, "each step's precomputation");
        let m = passes
            .match_cloud(&cloud, &grid.view(), &prepared, &Pose2::IDENTITY, &CTX)
            .unwrap();
        assert_eq!(m.pose, Some(Pose2::new(1.25, 0.0, 0.0)));
        assert_eq!((m.score, m.evaluations), (0.6, 7), "the search's");
        let fails = lc(0.55);
        let m = fails
            .match_cloud(&cloud, &grid.view(), &prepared, &Pose2::IDENTITY, &CTX)
            .unwrap();
        assert_eq!(m.pose, None, "at min_score the pair is no constraint");
        // A map prepared for another role is refused, not misread.
        let short = PreparedMaps(vec![None]);
        let e = passes
            .match_cloud(&cloud, &grid.view(), &short, &Pose2::IDENTITY, &CTX)
            .unwrap_err();
        assert!(e.to_string().contains("prepared for 1"), "{e}");
        assert!(LoopClosure::new(LoopClosureParams::default(), Vec::new()).is_err());
    }

    #[test]
    fn errors_and_non_finite_poses_name_the_step() {
        let grid = TiledGrid::new(0.05, vec![0.5]);
        let lc = LoopClosure::new(
            LoopClosureParams::default(),
            vec![
                ("search".into(), shift(1.0, 0.9) as Box<dyn ScanMatcher>),
                ("bad".into(), shift(f64::NAN, 0.9)),
            ],
        )
        .unwrap();
        let prepared = lc.prepare(&grid.view()).unwrap();
        let e = lc
            .match_cloud(&[], &grid.view(), &prepared, &Pose2::IDENTITY, &CTX)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("loop closure steps.1 (`bad`) returned a non-finite pose"),
            "{e}"
        );
    }
}
