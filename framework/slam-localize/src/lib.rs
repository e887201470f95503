/*!
Localization on a frozen grid map, as ROS amcl does it (Thrun, Burgard & Fox, *Probabilistic
Robotics*, ch. 8, `augmented_MCL` without its recovery; navigation/amcl with its defaults):
particles weighed by the likelihood field of the map ([`field`]), resampled with a sample
count that Fox's KLD bound adapts ([`kld_limit`]), reported as the weighted mean of the best
cluster ([`ParticleSet::estimate`]); and a global initialisation for an unknown start by
Cartographer's branch and bound over the whole map ([`GlobalSearch`]).

A library of its own so that the map store plugin that holds the particles
(`frozen_grid_particles`) and the tools that evaluate it share one implementation; it depends
on `slam-particles` for low-variance resampling and on `slam-scanmatch` for branch and bound.
*/

pub mod field;

use rayon::prelude::*;
use slam_core::grid::GridView;
use slam_core::rng::{StreamRng, standard_normal, uniform01};
use slam_core::{Pose2, ScanView, normalize_angle};
use slam_scanmatch::branch_and_bound::{BnbOptions, PrecomputationStack, search_bnb};
use slam_scanmatch::filter::Point;

pub use field::{BeamModel, LikelihoodField};

/// KLD-sampling's bin size (amcl's `pf_kdtree` keys: 0.5 m, 0.5 m, 10°).
pub const KLD_BIN: (f64, f64, f64) = (0.5, 0.5, 10.0 * std::f64::consts::PI / 180.0);

/// Fox 2003's sample count for `k` occupied bins: the number of samples that keeps the KL
/// divergence between the sampled and the true posterior below `err` with the normal
/// quantile `z`, as amcl's `pf_resample_limit` computes it (amcl passes its `kld_z` = 0.99
/// as that quantile itself; this follows amcl). One bin: `max`.
pub fn kld_limit(k: usize, err: f64, z: f64, min: usize, max: usize) -> usize {
    if k <= 1 {
        return max;
    }
    let k1 = (k - 1) as f64;
    let b = 2.0 / (9.0 * k1);
    let x = 1.0 - b + b.sqrt() * z;
    let n = (k1 / (2.0 * err) * x * x * x).ceil();
    (n as usize).clamp(min, max)
}

/// The particle filter's counts (amcl's `min_particles`, `max_particles`, `kld_err`, `kld_z`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleCount {
    pub min: usize,
    pub max: usize,
    pub kld_err: f64,
    pub kld_z: f64,
}

/// Weighted particles. Weights sum to 1.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ParticleSet {
    pub poses: Vec<Pose2>,
    pub weights: Vec<f64>,
}

fn bin_of(p: &Pose2) -> (i64, i64, i64) {
    (
        (p.x / KLD_BIN.0).floor() as i64,
        (p.y / KLD_BIN.1).floor() as i64,
        (normalize_angle(p.theta) / KLD_BIN.2).floor() as i64,
    )
}

impl ParticleSet {
    /// `n` particles drawn from a Gaussian around `mean` with standard deviations `sigma`
    /// (x, y, θ), equal weights (amcl's `initial_pose` with `initial_cov_*`).
    pub fn gaussian(mean: &Pose2, sigma: (f64, f64, f64), n: usize, rng: &mut StreamRng) -> Self {
        let poses = (0..n)
            .map(|_| {
                Pose2::new(
                    mean.x + sigma.0 * standard_normal(rng),
                    mean.y + sigma.1 * standard_normal(rng),
                    normalize_angle(mean.theta + sigma.2 * standard_normal(rng)),
                )
            })
            .collect();
        ParticleSet {
            poses,
            weights: vec![1.0 / n.max(1) as f64; n],
        }
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Multiplies each weight by the likelihood field's factor of `scan` at its pose and
    /// normalises (amcl `pf_update_sensor`). The factors are computed in parallel, each
    /// from its particle alone, and summed in order: the same weights whatever the thread
    /// count. Returns the mean factor (amcl's `total / n`, the input of its recovery).
    pub fn weigh(
        &mut self,
        field: &LikelihoodField,
        scan: &ScanView<'_>,
        model: &BeamModel,
    ) -> f64 {
        let factors: Vec<f64> = self
            .poses
            .par_iter()
            .map(|p| field.weigh(scan, p, model))
            .collect();
        for (w, f) in self.weights.iter_mut().zip(&factors) {
            *w *= f;
        }
        let total: f64 = self.weights.iter().sum();
        if total > 0.0 && total.is_finite() {
            for w in &mut self.weights {
                *w /= total;
            }
        } else {
            let n = self.weights.len().max(1) as f64;
            self.weights.iter_mut().for_each(|w| *w = 1.0 / n);
        }
        factors.iter().sum::<f64>() / factors.len().max(1) as f64
    }

    /// KLD-adaptive low-variance resampling (Fox 2003; amcl `pf_update_resample` draws one
    /// sample at a time until the bound over the bins filled so far is met). Here the
    /// `count.max` slots of one low-variance pass (`slam-particles`) are taken in a seeded
    /// random order until as many are taken as `kld_limit` asks for the bins they fill: a
    /// sample of the systematic draw, so copies stay in proportion to the weights. With
    /// `min == max` the count is fixed. Weights are equal afterwards.
    pub fn resample(&mut self, count: &SampleCount, rng: &mut StreamRng) {
        let slots =
            slam_particles::low_variance_indexes_n(&self.weights, count.max, uniform01(rng));
        let mut order: Vec<usize> = (0..slots.len()).collect();
        // Fisher–Yates, from the store's stream.
        for i in (1..order.len()).rev() {
            let j = (uniform01(rng) * (i + 1) as f64) as usize;
            order.swap(i, j.min(i));
        }
        let mut bins = std::collections::HashSet::new();
        let mut poses = Vec::with_capacity(count.max);
        for &o in &order {
            let p = self.poses[slots[o]];
            bins.insert(bin_of(&p));
            poses.push(p);
            if poses.len() >= count.min
                && poses.len()
                    >= kld_limit(bins.len(), count.kld_err, count.kld_z, count.min, count.max)
            {
                break;
            }
        }
        let n = poses.len();
        self.poses = poses;
        self.weights = vec![1.0 / n as f64; n];
    }

    /// The pose reported: the weighted mean (circular in θ) of the heaviest cluster, as amcl
    /// reports the mean of its heaviest kd-tree cluster. Clusters are grown greedily here:
    /// particles by decreasing weight join the first cluster whose seed (its heaviest
    /// particle) is within 1 m and 0.5 rad, or seed a new one. Also returns the particle
    /// nearest that mean.
    pub fn estimate(&self) -> (Pose2, usize) {
        if self.is_empty() {
            return (Pose2::IDENTITY, 0);
        }
        let mut order: Vec<usize> = (0..self.len()).collect();
        order.sort_by(|&a, &b| self.weights[b].total_cmp(&self.weights[a]).then(a.cmp(&b)));
        let near = |p: &Pose2, q: &Pose2| {
            (p.x - q.x).hypot(p.y - q.y) <= 1.0 && normalize_angle(p.theta - q.theta).abs() <= 0.5
        };
        // (seed, total weight, Σw·x, Σw·y, Σw·cos θ, Σw·sin θ)
        let mut clusters: Vec<(Pose2, [f64; 5])> = Vec::new();
        for &i in &order {
            let (p, w) = (self.poses[i], self.weights[i]);
            let c = match clusters.iter().position(|(seed, _)| near(seed, &p)) {
                Some(c) => c,
                None => {
                    clusters.push((p, [0.0; 5]));
                    clusters.len() - 1
                }
            };
            let s = &mut clusters[c].1;
            s[0] += w;
            s[1] += w * p.x;
            s[2] += w * p.y;
            s[3] += w * p.theta.cos();
            s[4] += w * p.theta.sin();
        }
        let best = clusters
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.1[0].total_cmp(&b.1.1[0]).then(b.0.cmp(&a.0)))
            .map(|(_, c)| c.1)
            .unwrap_or([1.0, 0.0, 0.0, 1.0, 0.0]);
        let (sw, sx, sy, sc, ss) = (best[0], best[1], best[2], best[3], best[4]);
        let mean = Pose2::new(sx / sw, sy / sw, ss.atan2(sc));
        let nearest = (0..self.len())
            .min_by(|&a, &b| {
                let d = |p: &Pose2| {
                    (p.x - mean.x).hypot(p.y - mean.y) + normalize_angle(p.theta - mean.theta).abs()
                };
                d(&self.poses[a]).total_cmp(&d(&self.poses[b]))
            })
            .unwrap_or(0);
        (mean, nearest)
    }
}

/// Branch and bound over a whole map, precomputed once: where a scan fits best with no
/// guess at all (Cartographer's `MatchFullSubmap`, `FastCorrelativeScanMatcher2D`).
pub struct GlobalSearch {
    stack: PrecomputationStack,
    center: Pose2,
    options: BnbOptions,
}

impl GlobalSearch {
    /// Precomputes the stack of `grid` (layer 0, unknown cells as `unknown`) over the
    /// rectangle `bounds` = (x0, y0, x1, y1) in metres; `depth` levels (Cartographer's
    /// `branch_and_bound_depth` is 7 for submaps; a whole map wants more, see the caller).
    pub fn new(
        grid: &GridView<'_>,
        bounds: (f64, f64, f64, f64),
        unknown: f32,
        depth: u32,
    ) -> Self {
        let (x0, y0, x1, y1) = bounds;
        let half = 0.5 * (x1 - x0).max(y1 - y0);
        GlobalSearch {
            stack: PrecomputationStack::new(grid, unknown, depth),
            center: Pose2::new(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0),
            options: BnbOptions {
                linear_search_window: half,
                angular_search_window: std::f64::consts::PI,
                min_score: 0.0,
            },
        }
    }

    pub fn bytes(&self) -> usize {
        self.stack.bytes()
    }

    /// The best pose of `points` (base frame) over the whole map and its score, or None.
    pub fn locate(&self, points: &[Point]) -> Option<(Pose2, f64)> {
        if points.is_empty() {
            return None;
        }
        search_bnb(&self.stack, points, &self.center, &self.options)
            .0
            .map(|m| (m.pose, m.score))
    }

    /// The best pose of each of `sectors` equal sectors of heading, each a branch and bound
    /// over the whole map, best first, keeping those that score at least `keep` times the
    /// best. One search returns one pose, and a world with a symmetric twin of the place
    /// (a corridor seen from either end) has two that score alike: a start seeded around the
    /// wrong one never recovers. The sectors together search what one full search does.
    pub fn candidates(&self, points: &[Point], sectors: usize, keep: f64) -> Vec<(Pose2, f64)> {
        if points.is_empty() || sectors == 0 {
            return Vec::new();
        }
        let width = 2.0 * std::f64::consts::PI / sectors as f64;
        let mut found: Vec<(Pose2, f64)> = (0..sectors)
            .into_par_iter()
            .filter_map(|k| {
                let center = Pose2::new(
                    self.center.x,
                    self.center.y,
                    normalize_angle(-std::f64::consts::PI + (k as f64 + 0.5) * width),
                );
                let o = BnbOptions {
                    angular_search_window: 0.5 * width,
                    ..self.options
                };
                search_bnb(&self.stack, points, &center, &o)
                    .0
                    .map(|m| (m.pose, m.score))
            })
            .collect();
        // Best first; ties in sector order (the collect keeps it).
        found.sort_by(|a, b| b.1.total_cmp(&a.1));
        let best = found.first().map_or(0.0, |f| f.1);
        found.retain(|f| f.1 >= keep * best);
        found
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use slam_core::rng::stream;

    #[test]
    fn kld_limit_is_amcls() {
        // amcl: k = 2 → (1/0.02)·(1 − 2/9 + √(2/9)·0.99)³.
        let x: f64 = 1.0 - 2.0 / 9.0 + (2.0f64 / 9.0).sqrt() * 0.99;
        assert_eq!(
            kld_limit(2, 0.01, 0.99, 1, 100_000),
            (50.0 * x.powi(3)).ceil() as usize
        );
        assert_eq!(kld_limit(1, 0.01, 0.99, 500, 5000), 5000);
        assert_eq!(kld_limit(3, 0.01, 0.99, 500, 5000), 500, "clamped to min");
        assert!(kld_limit(400, 0.01, 0.99, 500, 50_000) > kld_limit(100, 0.01, 0.99, 500, 50_000));
    }

    #[test]
    fn resampling_shrinks_a_concentrated_set_and_keeps_a_spread_one() {
        let count = SampleCount {
            min: 100,
            max: 3000,
            kld_err: 0.01,
            kld_z: 0.99,
        };
        let mut rng = stream(5, &[]);
        // Across a few bins' corners: a handful of bins, the least particles.
        let mut tight = ParticleSet::gaussian(
            &Pose2::new(1.0, 1.0, 0.0),
            (0.02, 0.02, 0.01),
            3000,
            &mut rng,
        );
        tight.resample(&count, &mut rng);
        // At most 8 bins: kld_limit(8) = 525.
        assert!(
            (100..=525).contains(&tight.len()),
            "a few bins: {}",
            tight.len()
        );
        // Inside one bin amcl keeps the most (`pf_resample_limit` of one bin).
        let mut one_bin = ParticleSet::gaussian(
            &Pose2::new(1.25, 1.25, 0.087),
            (0.01, 0.01, 0.005),
            3000,
            &mut rng,
        );
        one_bin.resample(&count, &mut rng);
        assert_eq!(one_bin.len(), 3000);
        let mut wide = ParticleSet::gaussian(&Pose2::IDENTITY, (10.0, 10.0, 3.0), 3000, &mut rng);
        wide.resample(&count, &mut rng);
        assert!(wide.len() > 2000, "{}", wide.len());
        // Weight moves copies: all weight on particle 7 → every copy is particle 7.
        let mut one = ParticleSet::gaussian(&Pose2::IDENTITY, (1.0, 1.0, 1.0), 50, &mut rng);
        let keep = one.poses[7];
        one.weights = (0..50).map(|i| if i == 7 { 1.0 } else { 0.0 }).collect();
        one.resample(
            &SampleCount {
                min: 50,
                max: 50,
                ..count
            },
            &mut rng,
        );
        assert!(one.poses.iter().all(|p| *p == keep));
    }

    #[test]
    fn the_estimate_is_the_heaviest_clusters_mean() {
        let set = ParticleSet {
            poses: vec![
                Pose2::new(0.0, 0.0, 0.1),
                Pose2::new(0.2, 0.0, -0.1),
                Pose2::new(5.0, 5.0, 2.0),
            ],
            weights: vec![0.3, 0.3, 0.4],
        };
        let (m, _) = set.estimate();
        assert!(
            (m.x - 0.1).abs() < 1e-12,
            "the heaviest cluster, not the heaviest particle: {m:?}"
        );
        let set = ParticleSet {
            weights: vec![0.45, 0.35, 0.2],
            ..set
        };
        let (m, near) = set.estimate();
        assert!((m.x - 0.0875).abs() < 1e-12 && m.y == 0.0, "{m:?}");
        assert!(near <= 1);
    }
}
