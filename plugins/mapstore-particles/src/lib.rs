/*!
Map store `"particles"`: the Rao-Blackwellised particle set of GMapping (Grisetti, Stachniss,
Burgard 2007; openslam_gmapping `gridfastslam/gridslamprocessor.cpp` and `.hxx`).

Each particle has a pose, a weight, a map and a node of a trajectory tree:
- **Weights.** A particle's log weight accumulates the matcher's log-likelihood of each scan
  (`Particle::weight`, reset to 0 at resampling) and, for choosing the best particle, a sum
  that is never reset (`weightSum`). Normalised weights are GMapping's `normalize`:
  `wᵢ ∝ exp((lᵢ − l_max) / (ogain · N))`, and `N_eff = 1 / Σ wᵢ²` ([`slam_particles`], which
  the `particle_submap_graphs` store shares).
- **Selective resampling.** Only when `N_eff < resample_threshold · N`, by low-variance
  (systematic) resampling with one uniform draw from the stream (seed, step)
  (`uniform_resampler::resampleIndexes`, `particlefilter/particlefilter.h`).
- **Best particle.** The one with the largest `weightSum` (`getBestParticleIndex`); its
  trajectory and map are the output.
- **Sharing.** A copied particle's map is a clone of a `TiledGrid`, which shares all 32×32
  tiles (GMapping's reference-counted patches); insertion unshares only the tiles it writes.
  Trajectories are a tree of `Arc` nodes, GMapping's `TNode`s: a copy shares its whole
  history, so resampling costs O(N) whatever the trajectory length.
- **Saved state.** Only the best particle: its map, pose and trajectory (docs/saved-state.md).
  The other particles are hypotheses the filter would have pruned on the next resamplings;
  the output is the best one's, and N maps would make the file N times larger (the tiles
  they share would have to be written once each, with the sharing recorded). `--continue`
  replicates the best particle N times, weights reset, as GMapping starts from one map.
*/

use std::collections::HashMap;
use std::sync::Arc;

use slam_core::capabilities::Capability;
use slam_core::grid::{GridState, GridView, TileKey, TiledGrid};
use slam_core::rng::{stream, uniform01};
use slam_core::stages::{
    CellLayout, HypothesisUpdate, InsertionTarget, MapStore, StepInfo, TrajectoryPoint,
};
use slam_core::{Pose2, Result, SlamError, Stage, StageKind, factory};
use slam_particles::{low_variance_indexes, normalize};

slam_core::params! {
    /// Parameters of the `particles` map store.
    pub struct ParticlesParams {
        /// Number of particles. Default 30: slam_gmapping `particles`.
        particles: usize = 30, range(1, 10000);
        /// Resample when N_eff < this × N. Default 0.5: slam_gmapping `resampleThreshold`.
        resample_threshold: f64 = 0.5, range(0.0, 1.0);
        /// Smoothing of the likelihood in the weights, `exp((l − l_max)/(ogain·N))`. Default 3:
        /// slam_gmapping `ogain`.
        ogain: f64 = 3.0, range(1e-6, 1e6);
        /// Grid cell side, metres. Default 0.05: slam_gmapping `delta`.
        resolution: f64 = 0.05, range(0.005, 1.0);
    }
}

/// A node of the trajectory tree: one processed scan of one line of ancestry.
#[derive(Debug)]
pub struct Node {
    pub point: TrajectoryPoint,
    pub parent: Option<Arc<Node>>,
}

impl Drop for Node {
    /// Unlinks a chain iteratively: a recursive drop of thousands of nodes would overflow
    /// the stack.
    fn drop(&mut self) {
        let mut next = self.parent.take();
        while let Some(n) = next {
            match Arc::try_unwrap(n) {
                Ok(mut node) => next = node.parent.take(),
                Err(_) => break,
            }
        }
    }
}

/// One particle.
#[derive(Clone, Debug)]
pub struct Particle {
    pub pose: Pose2,
    /// Log-likelihood accumulated since the last resampling (GMapping `weight`).
    pub weight: f64,
    /// Log-likelihood accumulated over the whole run (GMapping `weightSum`).
    pub weight_sum: f64,
    pub grid: TiledGrid,
    pub node: Option<Arc<Node>>,
}

/// The `particles` map store.
#[derive(Debug)]
pub struct ParticleStore {
    params: ParticlesParams,
    seed: u64,
    particles: Vec<Particle>,
    /// What `output_grid` shows for a particle that does not exist (before init).
    placeholder: TiledGrid,
    initialised: bool,
    inserted: bool,
    /// Normalised weights of the last update.
    weights: Vec<f64>,
    neff: f64,
    min_neff: f64,
    neff_sum: f64,
    updates: usize,
    resamplings: usize,
    /// Indexes of the last resampling (particle i is a copy of old particle `last_indexes[i]`).
    last_indexes: Vec<usize>,
    /// The run's memory budget, read at the first insertion.
    budget: Option<u64>,
    /// Upper bound of the bytes the particles' tiles hold (see `check_memory`).
    memory_bound: u64,
    /// The best particle's trajectory of the runs a loaded state holds.
    previous: Vec<TrajectoryPoint>,
    /// The set's size and tile counts at the end of input: `finish` keeps only the best
    /// particle, and `stats` reports the set as it was.
    at_finish: Option<SetCounts>,
    /// Particles given no insertion target this step, each `(copy, source)`: at the same pose
    /// with the same map as an earlier particle, they take its map once the scan is in
    /// (`end_step`).
    copies: Vec<(usize, usize)>,
}

/// What `stats` reports of the particle set as a whole.
#[derive(Clone, Copy, Debug)]
struct SetCounts {
    particles: usize,
    distinct_tiles: usize,
    particle_tiles: usize,
    refused_tiles: u64,
}

/// What `save_state` writes: the best particle (store format [`STATE_VERSION`]).
#[derive(serde::Serialize, serde::Deserialize)]
struct ParticleState {
    grid: GridState,
    pose: Pose2,
    /// Every run's trajectory, the saved ones first.
    trajectory: Vec<TrajectoryPoint>,
}

const STATE_TAG: &str = "particles";
const STATE_VERSION: u32 = 1;

impl ParticleStore {
    pub fn new(params: ParticlesParams, seed: u64) -> Self {
        ParticleStore {
            seed,
            particles: Vec::new(),
            placeholder: TiledGrid::new(params.resolution, vec![0.5]),
            initialised: false,
            inserted: false,
            weights: Vec::new(),
            neff: params.particles as f64,
            min_neff: params.particles as f64,
            neff_sum: 0.0,
            updates: 0,
            resamplings: 0,
            last_indexes: Vec::new(),
            budget: None,
            memory_bound: 0,
            previous: Vec::new(),
            at_finish: None,
            copies: Vec::new(),
            params,
        }
    }

    pub fn particles(&self) -> &[Particle] {
        &self.particles
    }

    /// Normalised weights after the last update.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    pub fn neff(&self) -> f64 {
        self.neff
    }

    pub fn resamplings(&self) -> usize {
        self.resamplings
    }

    /// Which old particle each particle was copied from at the last resampling.
    pub fn last_resampling(&self) -> &[usize] {
        &self.last_indexes
    }

    /// Distinct tiles held by all particles (shared ones once), and the sum of every
    /// particle's tiles: what sharing saves.
    pub fn tile_counts(&self) -> (usize, usize) {
        let mut distinct: Vec<*const f32> = Vec::new();
        let mut total = 0;
        for p in &self.particles {
            let v = p.grid.view();
            for t in v.tiles() {
                if !t.is_null() {
                    distinct.push(t.as_ptr());
                    total += 1;
                }
            }
        }
        distinct.sort_unstable();
        distinct.dedup();
        (distinct.len(), total)
    }

    /// Gives each particle left out of the last insertion the map of the particle it copies.
    fn share_copies(&mut self) {
        for (copy, source) in std::mem::take(&mut self.copies) {
            self.particles[copy].grid = self.particles[source].grid.clone();
        }
    }

    /// The set's counts as `stats` reports them: those at `finish` once it has run.
    fn set_counts(&self) -> SetCounts {
        if let Some(c) = self.at_finish {
            return c;
        }
        let (distinct_tiles, particle_tiles) = self.tile_counts();
        SetCounts {
            particles: self.particles.len(),
            distinct_tiles,
            particle_tiles,
            // The most of any particle's map (copies inherit their source's count).
            refused_tiles: self
                .particles
                .iter()
                .map(|p| p.grid.refused_tiles())
                .max()
                .unwrap_or(0),
        }
    }

    fn check_init(&self, what: &str) -> Result<()> {
        if self.initialised {
            Ok(())
        } else {
            Err(SlamError::new(format!(
                "the particles map store was asked for {what} before init"
            )))
        }
    }
}

/// The least memory `particles` maps need once one scan of `tiles` tiles has been inserted
/// into each, bytes: every particle then owns those tiles (insertion unshares what it writes),
/// and each map has its tile table. The maps only grow from there.
pub fn memory_estimate(particles: usize, tiles: usize, layers: usize) -> u64 {
    let tile = (layers * slam_core::grid::TILE_CELLS * std::mem::size_of::<f32>()) as u64;
    // Tile table entries (tile, read pointer, write pointer) of a table about as wide as the
    // footprint.
    let table = 3 * std::mem::size_of::<usize>() as u64;
    particles as u64 * tiles as u64 * (tile + table)
}

impl ParticleStore {
    /// Refuses an insertion whose maps might not fit in the run's memory budget
    /// (`slam_core::memory::budget`), before it allocates anything. The first insertion checks
    /// [`memory_estimate`]; later ones keep an upper bound of the maps' memory (the last exact
    /// count of distinct tiles plus every footprint inserted since, as if each tile were new)
    /// and count exactly only when that bound would pass the budget, so a long run pays for a
    /// count rarely.
    fn check_memory(&mut self, footprints: &[Vec<TileKey>]) -> Result<()> {
        use slam_core::memory::human;
        let layers = self.particles.first().map_or(1, |p| p.grid.layers());
        let tile = (layers * slam_core::grid::TILE_CELLS * std::mem::size_of::<f32>()) as u64;
        let budget = *self.budget.get_or_insert_with(slam_core::memory::budget);
        if !self.inserted {
            let tiles = footprints.iter().map(Vec::len).max().unwrap_or(0);
            let need = memory_estimate(self.particles.len(), tiles, layers);
            if need > budget {
                return Err(SlamError::new(format!(
                    "{} particles need at least {} for their maps ({} tiles of {layers} layers per particle after the first scan at resolution {} m), above the memory budget of {} (half the physical memory or address-space limit): use fewer particles or a coarser resolution",
                    self.particles.len(),
                    human(need),
                    tiles,
                    self.params.resolution,
                    human(budget)
                )));
            }
        }
        let worst = footprints.iter().map(|f| f.len() as u64).sum::<u64>() * tile;
        if self.memory_bound + worst > budget {
            self.memory_bound = self.tile_counts().0 as u64 * tile;
            if self.memory_bound + worst > budget {
                return Err(SlamError::new(format!(
                    "the maps of {} particles hold {} and this scan may add up to {}, above the memory budget of {} (half the physical memory or address-space limit): use fewer particles or a coarser resolution",
                    self.particles.len(),
                    human(self.memory_bound),
                    human(worst),
                    human(budget)
                )));
            }
        }
        self.memory_bound += worst;
        Ok(())
    }
}

impl MapStore for ParticleStore {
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
        let grid = TiledGrid::new(self.params.resolution, layout.defaults.clone());
        let n = self.params.particles;
        self.particles = (0..n)
            .map(|_| Particle {
                pose: *start,
                weight: 0.0,
                weight_sum: 0.0,
                grid: grid.clone(),
                node: None,
            })
            .collect();
        self.initialised = true;
        self.inserted = false;
        self.weights = vec![1.0 / n as f64; n];
        self.neff = n as f64;
        self.min_neff = n as f64;
        self.neff_sum = 0.0;
        self.updates = 0;
        self.resamplings = 0;
        self.last_indexes.clear();
        self.memory_bound = 0;
        self.previous.clear();
        Ok(())
    }

    fn hypotheses(&self) -> usize {
        self.particles.len()
    }

    fn pose(&self, hypothesis: usize) -> Pose2 {
        self.particles
            .get(hypothesis)
            .map_or(Pose2::IDENTITY, |p| p.pose)
    }

    fn resolution(&self) -> f64 {
        self.params.resolution
    }

    fn matching_grid(&self, hypothesis: usize) -> Option<GridView<'_>> {
        if !self.inserted {
            return None;
        }
        self.particles.get(hypothesis).map(|p| p.grid.view())
    }

    fn update(&mut self, step: &StepInfo, updates: &[HypothesisUpdate]) -> Result<()> {
        self.check_init("an update")?;
        self.share_copies();
        if updates.len() != self.particles.len() {
            return Err(SlamError::new(format!(
                "the particles map store has {} particles and got {} updates",
                self.particles.len(),
                updates.len()
            )));
        }
        for (i, u) in updates.iter().enumerate() {
            if !u.pose.is_finite() || !u.log_likelihood.is_finite() {
                return Err(SlamError::new(format!(
                    "step {}: particle {i} has a non-finite pose or likelihood ({:?}, {})",
                    step.step, u.pose, u.log_likelihood
                )));
            }
        }
        for (p, u) in self.particles.iter_mut().zip(updates) {
            p.pose = u.pose;
            if u.matched {
                p.weight += u.log_likelihood;
                p.weight_sum += u.log_likelihood;
            }
        }
        let n = self.particles.len();
        let log_w: Vec<f64> = self.particles.iter().map(|p| p.weight).collect();
        let (w, neff) = normalize(&log_w, 1.0 / (self.params.ogain * n as f64));
        self.weights = w;
        self.neff = neff;
        self.min_neff = self.min_neff.min(neff);
        self.neff_sum += neff;
        self.updates += 1;

        let point = TrajectoryPoint {
            scan_index: step.scan_index,
            stamp: step.stamp,
            pose: Pose2::IDENTITY,
        };
        let child = |p: &Particle, parent: &Option<Arc<Node>>| {
            Some(Arc::new(Node {
                point: TrajectoryPoint {
                    pose: p.pose,
                    ..point
                },
                parent: parent.clone(),
            }))
        };
        if neff < self.params.resample_threshold * n as f64 {
            let u = uniform01(&mut stream(self.seed, &[step.step]));
            let idx = low_variance_indexes(&self.weights, u);
            let old = std::mem::take(&mut self.particles);
            self.particles = idx
                .iter()
                .map(|&i| {
                    let src = &old[i];
                    Particle {
                        pose: src.pose,
                        weight: 0.0,
                        weight_sum: src.weight_sum,
                        grid: src.grid.clone(),
                        node: child(src, &src.node),
                    }
                })
                .collect();
            self.weights = vec![1.0 / n as f64; n];
            self.last_indexes = idx;
            self.resamplings += 1;
        } else {
            for p in &mut self.particles {
                p.node = child(p, &p.node);
            }
        }
        Ok(())
    }

    fn insertion_targets(
        &mut self,
        footprints: &[Vec<TileKey>],
    ) -> Result<Vec<InsertionTarget<'_>>> {
        self.check_init("insertion targets")?;
        if footprints.len() != self.particles.len() {
            return Err(SlamError::new(format!(
                "the particles map store has {} particles and got {} footprints",
                self.particles.len(),
                footprints.len()
            )));
        }
        self.check_memory(footprints)?;
        self.inserted |= footprints.iter().any(|f| !f.is_empty());
        self.share_copies();
        // Particles at the same pose with the same map (copies of one parent right after a
        // resampling, or every particle at the first scan) would write the same cells with
        // the same values: the scan goes into the first of them only, and the others take
        // its map in `end_step`, so they keep sharing its tiles instead of each copying them.
        let mut first_at: HashMap<[u64; 3], Vec<usize>> = HashMap::new();
        for (h, p) in self.particles.iter().enumerate() {
            let key = [
                p.pose.x.to_bits(),
                p.pose.y.to_bits(),
                p.pose.theta.to_bits(),
            ];
            let firsts = first_at.entry(key).or_default();
            let source = firsts.iter().copied().find(|&f| {
                footprints[f] == footprints[h]
                    && self.particles[f].grid.shares_every_tile_with(&p.grid)
            });
            match source {
                Some(f) => self.copies.push((h, f)),
                None => firsts.push(h),
            }
        }
        let copies = &self.copies;
        Ok(self
            .particles
            .iter_mut()
            .zip(footprints)
            .enumerate()
            .filter(|(h, _)| !copies.iter().any(|&(c, _)| c == *h))
            .map(|(h, (p, fp))| InsertionTarget {
                hypothesis: h as u32,
                pose: p.pose,
                quality: 1.0,
                grid: p.grid.view_mut(fp),
            })
            .collect())
    }

    fn end_step(&mut self, _step: &StepInfo) -> Result<()> {
        self.share_copies();
        Ok(())
    }

    /// End of input: only the best particle is kept. The result is its map and trajectory
    /// (GMapping's output, and what `save_state` writes); the other particles' own tiles,
    /// most of a long run's memory, are freed before the map is rasterised and written.
    fn finish(&mut self) -> Result<()> {
        self.share_copies();
        if self.particles.len() > 1 {
            self.at_finish = Some(self.set_counts());
            let best = self.best();
            self.particles.swap(0, best);
            self.particles.truncate(1);
            self.weights = vec![1.0];
        }
        Ok(())
    }

    fn best(&self) -> usize {
        let mut best = 0;
        for (i, p) in self.particles.iter().enumerate() {
            if p.weight_sum > self.particles[best].weight_sum {
                best = i;
            }
        }
        best
    }

    fn trajectory(&self, hypothesis: usize) -> Vec<TrajectoryPoint> {
        let mut out = Vec::new();
        let mut node = self.particles.get(hypothesis).and_then(|p| p.node.as_ref());
        while let Some(n) = node {
            out.push(n.point);
            node = n.parent.as_ref();
        }
        out.reverse();
        out
    }

    fn output_grid(&mut self, hypothesis: usize) -> GridView<'_> {
        match self.particles.get(hypothesis) {
            Some(p) => p.grid.view(),
            None => self.placeholder.view(),
        }
    }

    fn save_state(&self) -> Result<Vec<u8>> {
        self.check_init("its state")?;
        let best = self.best();
        let mut trajectory = self.previous.clone();
        trajectory.extend(self.trajectory(best));
        let p = &self.particles[best];
        slam_state::encode_store(
            STATE_TAG,
            STATE_VERSION,
            &ParticleState {
                grid: p.grid.to_state(),
                pose: p.pose,
                trajectory,
            },
        )
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<()> {
        self.check_init("to load a state")?;
        let state: ParticleState = slam_state::decode_store(STATE_TAG, STATE_VERSION, bytes)?;
        let defaults = self.particles[0].grid.defaults().to_vec();
        if state.grid.resolution != self.params.resolution || state.grid.defaults != defaults {
            return Err(SlamError::new(format!(
                "the saved map has {} m cells with layer defaults {:?}; this store makes {} m cells with {:?}",
                state.grid.resolution, state.grid.defaults, self.params.resolution, defaults
            )));
        }
        if !state.pose.is_finite() {
            return Err(SlamError::new(format!(
                "the saved pose is not finite: {:?}",
                state.pose
            )));
        }
        let grid = TiledGrid::from_state(&state.grid)
            .map_err(|e| SlamError::new(format!("the saved map: {e}")))?;
        // Every particle starts from the best one's map; clones share its tiles.
        for p in &mut self.particles {
            p.pose = state.pose;
            p.grid = grid.clone();
        }
        self.inserted = grid.allocated_tiles() > 0;
        let layers = defaults.len();
        self.memory_bound = (grid.allocated_tiles()
            * layers
            * slam_core::grid::TILE_CELLS
            * std::mem::size_of::<f32>()) as u64;
        self.previous = state.trajectory;
        Ok(())
    }

    fn stats(&self) -> Vec<(String, f64)> {
        let c = self.set_counts();
        let mean_neff = if self.updates == 0 {
            self.params.particles as f64
        } else {
            self.neff_sum / self.updates as f64
        };
        vec![
            ("particles".to_owned(), c.particles as f64),
            ("neff_last".to_owned(), self.neff),
            ("neff_min".to_owned(), self.min_neff),
            ("neff_mean".to_owned(), mean_neff),
            ("resamplings".to_owned(), self.resamplings as f64),
            ("processed_scans".to_owned(), self.updates as f64),
            ("distinct_tiles".to_owned(), c.distinct_tiles as f64),
            ("particle_tiles".to_owned(), c.particle_tiles as f64),
            // Tiles the grid bound refused (slam_core::grid::MAX_TABLE_TILES), the most of any
            // particle's map.
            ("refused_tiles".to_owned(), c.refused_tiles as f64),
        ]
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![
        factory::<ParticlesParams>(
            StageKind::MapStore,
            "particles",
            env!("CARGO_PKG_VERSION"),
            "GMapping's particle set: per-particle maps and trajectory tree, selective resampling",
            |p, seed| Ok(Stage::MapStore(Box::new(ParticleStore::new(p, seed)))),
        )
        .with_capabilities(&[
            (Capability::KeepsHypotheses, true),
            (Capability::NeedsStochasticTracker, true),
            (Capability::NeedsLikelihood, true),
            (Capability::SubmitsPoseGraphs, false),
            (Capability::ClosesLoops, false),
        ]),
    ]
}

#[cfg(test)]
mod tests;
