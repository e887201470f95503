/*!
Particle-set arithmetic shared by the particle map stores (`particles`,
plugins/mapstore-particles, and `particle_submap_graphs`, plugins/mapstore-particle-graphs):
GMapping's weight normalisation ([`normalize`]), the effective sample size
([`effective_sample_size`]) and low-variance (systematic) resampling ([`low_variance_indexes`];
openslam_gmapping `gridfastslam/gridslamprocessor.hxx` and `particlefilter/particlefilter.h`).

A crate of its own rather than a module of an existing framework crate: it is neither a stage
contract (`slam-core`) nor a motion model (`slam-motion`, which the trackers share), and the
stores need nothing else from either. Plain functions over slices of weights, with no
dependency at all; the stores draw the one uniform number a resampling takes from their own
seeded streams.
*/

/// GMapping's `normalize`: weights ∝ exp((l − l_max)·gain), summing to 1, and N_eff.
pub fn normalize(log_weights: &[f64], gain: f64) -> (Vec<f64>, f64) {
    let lmax = log_weights
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let w: Vec<f64> = log_weights
        .iter()
        .map(|l| (gain * (l - lmax)).exp())
        .collect();
    let sum: f64 = w.iter().sum();
    let w: Vec<f64> = w.iter().map(|x| x / sum).collect();
    let neff = effective_sample_size(&w);
    (w, neff)
}

/// `N_eff = 1 / Σ wᵢ²` of normalised weights (GMapping's `m_neff`).
pub fn effective_sample_size(weights: &[f64]) -> f64 {
    1.0 / weights.iter().map(|x| x * x).sum::<f64>()
}

/// Low-variance (systematic) resampling with one uniform draw `u` in [0, 1): the indexes of
/// the particles to copy, as GMapping's `uniform_resampler::resampleIndexes`.
pub fn low_variance_indexes(weights: &[f64], u: f64) -> Vec<usize> {
    low_variance_indexes_n(weights, weights.len(), u)
}

/// [`low_variance_indexes`] drawing `n` indexes (a set that grows or shrinks, as KLD
/// sampling's in `slam-localize`).
pub fn low_variance_indexes_n(weights: &[f64], n: usize, u: f64) -> Vec<usize> {
    let m = weights.len();
    let total: f64 = weights.iter().sum();
    let interval = total / n as f64;
    let mut target = interval * u;
    let mut cum = 0.0;
    let mut out = Vec::with_capacity(n);
    for (i, w) in weights.iter().enumerate() {
        cum += w;
        while cum > target && out.len() < n {
            out.push(i);
            target += interval;
        }
    }
    // Rounding can leave the last slot unfilled; it belongs to the last weighted particle.
    while out.len() < n {
        out.push(weights.iter().rposition(|w| *w > 0.0).unwrap_or(m - 1));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalisation_is_gmappings() {
        let (w, neff) = normalize(&[-10.0, -10.0 + 2f64.ln(), -1e9], 1.0);
        assert!((w[0] - 1.0 / 3.0).abs() < 1e-12 && (w[1] - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(w[2], 0.0);
        assert!((neff - 1.0 / (1.0 / 9.0 + 4.0 / 9.0)).abs() < 1e-12);
        // The gain flattens: with gain 1/2 the ratio is √2.
        let (w, _) = normalize(&[0.0, 2f64.ln()], 0.5);
        assert!((w[1] / w[0] - 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn effective_sample_size_counts_equal_weights() {
        assert_eq!(effective_sample_size(&[0.25; 4]), 4.0);
        assert_eq!(effective_sample_size(&[1.0, 0.0, 0.0]), 1.0);
    }

    #[test]
    fn low_variance_resampling_copies_in_proportion_to_weight() {
        // Weights 0.5, 0.25, 0.125, 0.125 of 8 draws: exactly 4, 2, 1, 1 copies for any u.
        let w = [0.5, 0.25, 0.125, 0.125, 0.0, 0.0, 0.0, 0.0];
        for u in [0.0, 0.3, 0.999] {
            let idx = low_variance_indexes(&w, u);
            let count = |k| idx.iter().filter(|&&i| i == k).count();
            assert_eq!(idx.len(), 8);
            assert_eq!(
                (count(0), count(1), count(2), count(3), count(4)),
                (4, 2, 1, 1, 0),
                "u {u}: {idx:?}"
            );
            assert!(idx.windows(2).all(|p| p[0] <= p[1]), "sorted");
        }
        // Twice as many draws: twice the copies.
        let idx = low_variance_indexes_n(&w, 16, 0.5);
        assert_eq!(idx.iter().filter(|&&i| i == 0).count(), 8);
        assert_eq!(idx.len(), 16);
        // Each particle gets ⌊N·w⌋ or ⌈N·w⌉ copies.
        let w = [0.3, 0.05, 0.4, 0.25];
        for k in 0..20 {
            let idx = low_variance_indexes(&w, k as f64 / 20.0);
            for (i, wi) in w.iter().enumerate() {
                let c = idx.iter().filter(|&&j| j == i).count() as f64;
                assert!(c >= (4.0 * wi).floor() && c <= (4.0 * wi).ceil());
            }
        }
    }
}
