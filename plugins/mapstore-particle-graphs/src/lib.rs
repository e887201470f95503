/*!
Map store `"particle_submap_graphs"`: a particle set whose particles each carry a whole
Cartographer submap graph — their own submaps, nodes, loop-closure constraints and pose-graph
optimisations — so that loop-closure hypotheses compete (multi-hypothesis graph SLAM).

It composes the two stores it is made of rather than re-implementing them:
- each particle is a [`SubmapGraphStore`] (`slam-submaps`, the `submap_graph` store): local
  SLAM in the particle's local frame, two active submaps, motion filter, the constraint search
  of the pipeline's `[loop_closure]` (one role shared by every particle), graph;
- the set is GMapping's, as in the `particles` store (`slam-particles`): log weights from the
  matcher's likelihood, normalised as GMapping's `normalize` (`exp((l − l_max)/(ogain·N))`),
  selective low-variance resampling when `N_eff < resample_threshold · N`, the best particle by
  its weight summed over the run.

What is new is how loop closures enter the weights. When a particle's search finds a
loop-closure constraint, the particle keeps it in its graph with probability
`loop_closure_acceptance` and leaves it out otherwise, drawing from the stream (seed, step,
particle, constraint), so particles differ in which closures they believe. Each time a
particle's graph is optimised, the likelihood of all its loop-closure measurements under the
optimised poses is evaluated as a two-component mixture (a robust "inlier or outlier" model):
an accepted constraint with error e contributes `−½ (|e_xy|²/σ_xy² + e_θ²/σ_θ²)`, a rejected
one the outlier level `−½ loop_closure_outlier_chi2`. The change of that sum since the
particle's previous optimisation is added to its log weight. A particle that accepted a false
closure ends with large residuals and loses weight; one that rejected true closures pays the
outlier level for each; resampling keeps the consistent ones. Since the acceptance is drawn
from its prior, the prior cancels from the importance weight, which carries only the
measurement likelihood.

The engine asks for pose graphs until none is left, one per particle at most, so every
particle that is due for an optimisation gets one (`pose_graph` hands them out in particle
order). Clones of a particle share its grids' tiles, precomputation stacks and node clouds.
*/

use rayon::prelude::*;
use slam_core::capabilities::Capability;
use slam_core::grid::{GridView, TileKey, TiledGrid};
use slam_core::params::{ParamSpec, ParamValues, Params};
use slam_core::rng::{stream, uniform01};
use slam_core::stages::{
    CellLayout, HypothesisUpdate, InsertionTarget, MapStore, OptimizeReport, PoseGraph, StepInfo,
    TrajectoryPoint,
};
use slam_core::{Pose2, Result, SlamError, Stage, StageKind, factory, normalize_angle};
use slam_particles::{low_variance_indexes, normalize};
use slam_submaps::{SubmapGraphStore, SubmapParams};

slam_core::params! {
    /// The particle-set keys of the `particle_submap_graphs` store.
    pub struct ParticleKeys {
        /// Number of particles, each with its own submap graph. Default 8: every particle
        /// runs Cartographer's constraint search, so the cost grows with it.
        particles: usize = 8, range(1, 1000);
        /// Resample when N_eff < this × N. Default 0.5: slam_gmapping `resampleThreshold`.
        resample_threshold: f64 = 0.5, range(0.0, 1.0);
        /// Smoothing of the log weights, `exp((l − l_max)/(ogain·N))`. Default 3: slam_gmapping
        /// `ogain`.
        ogain: f64 = 3.0, range(1e-6, 1e6);
        /// Probability that a particle keeps a loop closure its search found. Default 0.8.
        loop_closure_acceptance: f64 = 0.8, range(0.0, 1.0);
        /// Standard deviation of an accepted loop closure's translation error after
        /// optimisation, metres. Default 0.1 (half of Hess et al.'s 20 cm true-positive bound).
        loop_closure_sigma_xy: f64 = 0.1, range(1e-6, 100.0);
        /// ... and of its rotation error, radians. Default 0.035 (2°).
        loop_closure_sigma_theta: f64 = 0.035, range(1e-6, 7.0);
        /// χ² level of a rejected (outlier) loop closure in the weights. Default 9 (3 σ).
        loop_closure_outlier_chi2: f64 = 9.0, range(0.0, 1e6);
    }
}

/// Parameters: the particle-set keys and every key of the `submap_graph` store, which each
/// particle's graph uses.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct ParticleGraphParams {
    pub set: ParticleKeys,
    pub graph: SubmapParams,
}

impl Params for ParticleGraphParams {
    fn specs() -> Vec<ParamSpec> {
        let mut s = ParticleKeys::specs();
        s.extend(SubmapParams::specs());
        s
    }

    fn from_values(v: &ParamValues) -> std::result::Result<Self, String> {
        Ok(ParticleGraphParams {
            set: ParticleKeys::from_values(v)?,
            graph: SubmapParams::from_values(v)?,
        })
    }

    fn to_values(&self) -> ParamValues {
        let mut v = self.set.to_values();
        v.0.extend(self.graph.to_values().0);
        v
    }
}

/// The mixture log-likelihood of loop-closure measurements, given (accepted, error at the
/// optimised poses) for each: `−½ (|e_xy|²/σ_xy² + e_θ²/σ_θ²)` for an accepted one, the outlier
/// level `−½ χ²_out` for a rejected one.
pub fn closure_log_likelihood(errors: &[(bool, Pose2)], keys: &ParticleKeys) -> f64 {
    errors
        .iter()
        .map(|(accepted, e)| {
            if *accepted {
                let t = (e.x * e.x + e.y * e.y) / keys.loop_closure_sigma_xy.powi(2);
                let r = normalize_angle(e.theta).powi(2) / keys.loop_closure_sigma_theta.powi(2);
                -0.5 * (t + r)
            } else {
                -0.5 * keys.loop_closure_outlier_chi2
            }
        })
        .sum()
}

/// One particle: a submap graph and its weights.
#[derive(Clone, Debug)]
struct Particle {
    graph: SubmapGraphStore,
    /// Log weight since the last resampling.
    weight: f64,
    /// Matcher log-likelihood summed over the run (GMapping `weightSum`).
    likelihood_sum: f64,
    /// Log-likelihood of the loop-closure measurements at the last optimisation.
    closures: f64,
    /// Loop closures already given an acceptance draw.
    closures_drawn: usize,
}

/// The `particle_submap_graphs` store.
#[derive(Debug)]
pub struct ParticleGraphStore {
    p: ParticleGraphParams,
    seed: u64,
    particles: Vec<Particle>,
    /// The host's `[loop_closure]`, which every particle's graph searches with.
    loop_closure: Option<std::sync::Arc<slam_core::loop_closure::LoopClosure>>,
    placeholder: TiledGrid,
    /// Next particle `pose_graph` looks at, and the one whose graph is out.
    cursor: usize,
    handed_out: Option<usize>,
    neff: f64,
    neff_min: f64,
    neff_sum: f64,
    updates: usize,
    resamplings: usize,
    closures_accepted: usize,
    closures_rejected: usize,
    /// The run's memory budget (`slam_core::memory::budget`), read at the first insertion.
    budget: Option<u64>,
    /// Upper bound of the bytes the particles' maps hold (see `check_memory`).
    memory_bound: u64,
    /// Cell layers of the grids, from the layout.
    layers: usize,
}

impl ParticleGraphStore {
    pub fn new(p: ParticleGraphParams, seed: u64) -> Self {
        let n = p.set.particles as f64;
        ParticleGraphStore {
            placeholder: TiledGrid::new(p.graph.resolution, vec![0.5]),
            p,
            seed,
            particles: Vec::new(),
            loop_closure: None,
            cursor: 0,
            handed_out: None,
            neff: n,
            neff_min: n,
            neff_sum: 0.0,
            updates: 0,
            resamplings: 0,
            closures_accepted: 0,
            closures_rejected: 0,
            budget: None,
            memory_bound: 0,
            layers: 1,
        }
    }

    /// Bytes the particles' maps hold, each tile and precomputation stack counted once
    /// however many particles share it.
    pub fn memory_bytes(&self) -> u64 {
        let (mut tiles, mut stacks) = (Vec::new(), Vec::new());
        for q in &self.particles {
            q.graph.memory_parts(&mut tiles, &mut stacks);
        }
        tiles.sort_unstable();
        tiles.dedup();
        stacks.sort_unstable();
        stacks.dedup();
        tiles.len() as u64 * self.tile_bytes() + stacks.iter().map(|s| s.1 as u64).sum::<u64>()
    }

    fn tile_bytes(&self) -> u64 {
        (self.layers * slam_core::grid::TILE_CELLS * std::mem::size_of::<f32>()) as u64
    }

    /// Refuses an insertion whose maps might not fit in the run's memory budget, before it
    /// allocates anything, as the `particles` store does. Each particle writes the scan into
    /// its active submaps and a one-scan grid, so a step may add up to (active submaps + 1) ×
    /// footprint tiles per particle; the store keeps an upper bound of its memory (the last
    /// exact count plus every step's worst case since) and counts exactly only when that bound
    /// would pass the budget. Precomputation stacks of finished submaps are counted in the
    /// exact count (they are built after a step's insertion, from tiles already counted).
    fn check_memory(&mut self, footprints: &[Vec<TileKey>]) -> Result<()> {
        use slam_core::memory::human;
        let budget = *self.budget.get_or_insert_with(slam_core::memory::budget);
        let tile = self.tile_bytes();
        let worst = self
            .particles
            .iter()
            .zip(footprints)
            .map(|(q, f)| (q.graph.active_submaps().max(1) as u64 + 1) * f.len() as u64)
            .sum::<u64>()
            * tile;
        if self.memory_bound + worst > budget {
            self.memory_bound = self.memory_bytes();
            if self.memory_bound + worst > budget {
                return Err(SlamError::new(format!(
                    "the submap graphs of {} particles hold {} and this scan may add up to {}, above the memory budget of {} (half the physical memory or address-space limit): use fewer particles or a coarser resolution",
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

    /// [`check_memory`](Self::check_memory) against a given budget, for tests.
    #[cfg(test)]
    pub(crate) fn set_budget(&mut self, bytes: u64) {
        self.budget = Some(bytes);
    }

    /// Normalised weights.
    pub fn weights(&self) -> Vec<f64> {
        let log_w: Vec<f64> = self.particles.iter().map(|q| q.weight).collect();
        normalize(&log_w, self.gain()).0
    }

    pub fn resamplings(&self) -> usize {
        self.resamplings
    }

    fn gain(&self) -> f64 {
        1.0 / (self.p.set.ogain * self.particles.len().max(1) as f64)
    }

    fn closure_likelihood(&self, graph: &SubmapGraphStore) -> f64 {
        closure_log_likelihood(&graph.loop_closure_errors(), &self.p.set)
    }

    fn check(&self, what: &str) -> Result<()> {
        if self.particles.is_empty() {
            Err(SlamError::new(format!(
                "the particle_submap_graphs store was asked for {what} before init"
            )))
        } else {
            Ok(())
        }
    }

    /// That a step brought one `what` per particle.
    fn check_one_per_particle(&self, got: usize, what: &str) -> Result<()> {
        if got == self.particles.len() {
            Ok(())
        } else {
            Err(SlamError::new(format!(
                "the particle_submap_graphs store has {} particles and got {got} {what}",
                self.particles.len()
            )))
        }
    }
}

impl MapStore for ParticleGraphStore {
    fn init(&mut self, layout: &CellLayout, start: &Pose2) -> Result<()> {
        let mut graph = SubmapGraphStore::new(self.p.graph.clone());
        if let Some(lc) = &self.loop_closure {
            graph.attach_loop_closure(std::sync::Arc::clone(lc))?;
        }
        graph.init(layout, start)?;
        let n = self.p.set.particles;
        let loop_closure = self.loop_closure.take();
        *self = ParticleGraphStore::new(self.p.clone(), self.seed);
        self.loop_closure = loop_closure;
        self.layers = layout.names.len().max(1);
        self.particles = vec![
            Particle {
                graph,
                weight: 0.0,
                likelihood_sum: 0.0,
                closures: 0.0,
                closures_drawn: 0,
            };
            n
        ];
        Ok(())
    }

    fn hypotheses(&self) -> usize {
        self.particles.len()
    }

    fn pose(&self, h: usize) -> Pose2 {
        self.particles
            .get(h)
            .map_or(Pose2::IDENTITY, |q| q.graph.pose(0))
    }

    fn map_pose(&self, h: usize) -> Pose2 {
        self.particles
            .get(h)
            .map_or(Pose2::IDENTITY, |q| q.graph.map_pose(0))
    }

    fn resolution(&self) -> f64 {
        self.p.graph.resolution
    }

    fn matching_grid(&self, h: usize) -> Option<GridView<'_>> {
        self.particles.get(h)?.graph.matching_grid(0)
    }

    /// Every particle's graph is told: each makes its own nodes of the scan.
    fn observe(
        &mut self,
        step: &StepInfo,
        observation: &slam_core::stages::Observation<'_>,
    ) -> Result<()> {
        for q in &mut self.particles {
            q.graph.observe(step, observation)?;
        }
        Ok(())
    }

    fn update(&mut self, step: &StepInfo, updates: &[HypothesisUpdate]) -> Result<()> {
        self.check("an update")?;
        self.check_one_per_particle(updates.len(), "updates")?;
        for (i, (q, u)) in self.particles.iter_mut().zip(updates).enumerate() {
            if !u.log_likelihood.is_finite() {
                return Err(SlamError::new(format!(
                    "step {}: particle {i} has a non-finite likelihood {}",
                    step.step, u.log_likelihood
                )));
            }
            q.graph
                .update(step, std::slice::from_ref(u))
                .map_err(|e| SlamError::new(format!("particle {i}: {e}")))?;
            if u.matched {
                q.weight += u.log_likelihood;
                q.likelihood_sum += u.log_likelihood;
            }
        }
        let n = self.particles.len();
        let log_w: Vec<f64> = self.particles.iter().map(|q| q.weight).collect();
        let (w, neff) = normalize(&log_w, self.gain());
        self.neff = neff;
        self.neff_min = self.neff_min.min(neff);
        self.neff_sum += neff;
        self.updates += 1;
        if neff < self.p.set.resample_threshold * n as f64 {
            let u = uniform01(&mut stream(self.seed, &[step.step]));
            let idx = low_variance_indexes(&w, u);
            let old = std::mem::take(&mut self.particles);
            self.particles = idx
                .iter()
                .map(|&i| Particle {
                    weight: 0.0,
                    ..old[i].clone()
                })
                .collect();
            self.resamplings += 1;
        }
        Ok(())
    }

    fn insertion_targets(
        &mut self,
        footprints: &[Vec<TileKey>],
    ) -> Result<Vec<InsertionTarget<'_>>> {
        self.check("insertion targets")?;
        self.check_one_per_particle(footprints.len(), "footprints")?;
        self.check_memory(footprints)?;
        let mut out = Vec::new();
        for (h, (q, fp)) in self.particles.iter_mut().zip(footprints).enumerate() {
            for mut t in q.graph.insertion_targets(std::slice::from_ref(fp))? {
                t.hypothesis = h as u32;
                out.push(t);
            }
        }
        Ok(out)
    }

    fn end_step(&mut self, step: &StepInfo) -> Result<()> {
        self.check("end_step")?;
        // The particles' constraint searches are independent; each keeps its pairs' order.
        self.particles
            .par_iter_mut()
            .enumerate()
            .try_for_each(|(i, q)| {
                q.graph
                    .end_step(step)
                    .map_err(|e| SlamError::new(format!("particle {i}: {e}")))
            })?;
        let acceptance = self.p.set.loop_closure_acceptance;
        let (seed, accepted, rejected) = (
            self.seed,
            &mut self.closures_accepted,
            &mut self.closures_rejected,
        );
        for (h, q) in self.particles.iter_mut().enumerate() {
            q.closures_drawn = q.graph.choose_loop_closures(q.closures_drawn, |k| {
                let u = uniform01(&mut stream(seed, &[step.step, h as u64, k as u64]));
                let keep = u < acceptance;
                if keep {
                    *accepted += 1;
                } else {
                    *rejected += 1;
                }
                keep
            });
        }
        self.cursor = 0;
        Ok(())
    }

    fn pose_graph(&mut self) -> Option<PoseGraph> {
        while self.cursor < self.particles.len() {
            let h = self.cursor;
            self.cursor += 1;
            if let Some(g) = self.particles[h].graph.pose_graph() {
                self.handed_out = Some(h);
                return Some(g);
            }
        }
        None
    }

    fn apply_optimization(&mut self, report: &OptimizeReport) -> Result<()> {
        let Some(h) = self.handed_out.take() else {
            return Err(SlamError::new(
                "apply_optimization without a pose graph handed out",
            ));
        };
        self.particles[h]
            .graph
            .apply_optimization(report)
            .map_err(|e| SlamError::new(format!("particle {h}: {e}")))?;
        let now = self.closure_likelihood(&self.particles[h].graph);
        let q = &mut self.particles[h];
        q.weight += now - q.closures;
        q.closures = now;
        Ok(())
    }

    fn finish(&mut self) -> Result<()> {
        self.check("finish")?;
        for q in &mut self.particles {
            q.graph.finish()?;
        }
        self.cursor = 0;
        Ok(())
    }

    fn best(&self) -> usize {
        let score = |q: &Particle| q.likelihood_sum + q.closures;
        let mut best = 0;
        for (i, q) in self.particles.iter().enumerate() {
            if score(q) > score(&self.particles[best]) {
                best = i;
            }
        }
        best
    }

    fn trajectory(&self, h: usize) -> Vec<TrajectoryPoint> {
        self.particles
            .get(h)
            .map_or_else(Vec::new, |q| q.graph.trajectory(0))
    }

    fn final_pose_graph(&self, h: usize) -> Option<slam_core::stages::PoseGraph> {
        self.particles.get(h)?.graph.final_pose_graph(0)
    }

    fn output_grid(&mut self, h: usize) -> GridView<'_> {
        match self.particles.get_mut(h) {
            Some(q) => q.graph.output_grid(0),
            None => self.placeholder.view(),
        }
    }

    fn attach_loop_closure(
        &mut self,
        loop_closure: std::sync::Arc<slam_core::loop_closure::LoopClosure>,
    ) -> Result<()> {
        self.loop_closure = Some(loop_closure);
        Ok(())
    }

    fn stats(&self) -> Vec<(String, f64)> {
        let mean_neff = if self.updates == 0 {
            self.p.set.particles as f64
        } else {
            self.neff_sum / self.updates as f64
        };
        let mut out = vec![
            ("particles".to_owned(), self.particles.len() as f64),
            ("neff_last".to_owned(), self.neff),
            ("neff_min".to_owned(), self.neff_min),
            ("neff_mean".to_owned(), mean_neff),
            ("resamplings".to_owned(), self.resamplings as f64),
            ("map_bytes".to_owned(), self.memory_bytes() as f64),
            ("processed_scans".to_owned(), self.updates as f64),
            (
                "loop_closures_kept_by_draws".to_owned(),
                self.closures_accepted as f64,
            ),
            (
                "loop_closures_left_out_by_draws".to_owned(),
                self.closures_rejected as f64,
            ),
        ];
        // The reported particle's graph, under its own names.
        if let Some(q) = self.particles.get(self.best()) {
            out.push(("best_closure_log_likelihood".to_owned(), q.closures));
            out.extend(q.graph.stats());
        }
        out
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![factory::<ParticleGraphParams>(
        StageKind::MapStore,
        "particle_submap_graphs",
        env!("CARGO_PKG_VERSION"),
        "particles that each carry a Cartographer submap graph; loop closures drawn per particle and weighted by their residuals",
        |p, seed| Ok(Stage::MapStore(Box::new(ParticleGraphStore::new(p, seed)))),
    )
    .with_capabilities(&[
        (Capability::KeepsHypotheses, true),
        // Its particles also differ by the loop closures each one draws, and are weighed by
        // their residuals as well as by the matcher's likelihood: neither alone degenerates it.
        (Capability::NeedsStochasticTracker, false),
        (Capability::NeedsLikelihood, false),
        (Capability::SubmitsPoseGraphs, true),
        (Capability::ClosesLoops, true),
    ])]
}

#[cfg(test)]
mod tests;
