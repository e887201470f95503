//! amcl's likelihood field (`map_update_cspace` + `LikelihoodFieldModel`,
//! navigation/amcl `map/map_cspace.cpp`, `sensors/amcl_laser.cpp`): the distance from every
//! cell to the nearest occupied cell, capped at `max_dist`, and the z_hit/z_rand mixture of
//! a Gaussian of that distance at each subsampled beam end.
//!
//! amcl grows the distances by a brushfire over the 8-neighbourhood; here they are the exact
//! Euclidean distances (Felzenszwalb & Huttenlocher's separable transform), which the
//! brushfire approximates. Cells off the map read `max_dist`, as amcl's do.

use slam_core::{Pose2, ScanView};

/// A map frozen for localization: geometry and, per cell, the distance to the nearest
/// occupied cell (m, at most `max_dist`).
#[derive(Clone, Debug)]
pub struct LikelihoodField {
    pub width: usize,
    pub height: usize,
    pub resolution: f64,
    pub origin_x: f64,
    pub origin_y: f64,
    pub max_dist: f64,
    dist: Vec<f32>,
}

/// The sensor model's parameters (amcl's `laser_*` parameters).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeamModel {
    pub z_hit: f64,
    pub z_rand: f64,
    pub sigma_hit: f64,
    /// Beams used per scan, evenly spaced over the scan (amcl `laser_max_beams`).
    pub max_beams: usize,
}

const INF: f64 = 1e20;

/// 1-D squared distance transform of `f` (Felzenszwalb & Huttenlocher 2012), into `d`.
fn dt1(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let mut k = 0usize;
    v[0] = 0;
    z[0] = -INF;
    z[1] = INF;
    for q in 1..n {
        let mut s;
        loop {
            let p = v[k];
            s = ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64))
                / (2.0 * q as f64 - 2.0 * p as f64);
            if s <= z[k] && k > 0 {
                k -= 1;
            } else {
                break;
            }
        }
        if s <= z[k] {
            // k == 0 and the new parabola is below the first everywhere left of it.
            v[0] = q;
            z[0] = -INF;
            z[1] = INF;
            continue;
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = INF;
    }
    k = 0;
    for (q, dq) in d.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        let dx = q as f64 - p as f64;
        *dq = dx * dx + f[p];
    }
}

impl LikelihoodField {
    /// Distances to the cells where `occupied[j * width + i]` holds; cell (i, j) covers
    /// x ∈ [origin_x + i·res, …), row 0 the lowest y (map_server's grid read bottom-up).
    pub fn new(
        width: usize,
        height: usize,
        resolution: f64,
        origin: (f64, f64),
        occupied: &[bool],
        max_dist: f64,
    ) -> LikelihoodField {
        assert_eq!(occupied.len(), width * height, "one flag per cell");
        let n = width.max(height);
        let (mut f, mut d) = (vec![0.0; n], vec![0.0; n]);
        let (mut v, mut z) = (vec![0usize; n], vec![0.0; n + 1]);
        let mut sq: Vec<f64> = occupied
            .iter()
            .map(|&o| if o { 0.0 } else { INF })
            .collect();
        // Columns, then rows: the separable squared Euclidean transform.
        for i in 0..width {
            for j in 0..height {
                f[j] = sq[j * width + i];
            }
            dt1(&f[..height], &mut d[..height], &mut v, &mut z);
            for j in 0..height {
                sq[j * width + i] = d[j];
            }
        }
        for j in 0..height {
            let row = &mut sq[j * width..(j + 1) * width];
            f[..width].copy_from_slice(row);
            dt1(&f[..width], &mut d[..width], &mut v, &mut z);
            row.copy_from_slice(&d[..width]);
        }
        let dist = sq
            .iter()
            .map(|&s| (s.sqrt() * resolution).min(max_dist) as f32)
            .collect();
        LikelihoodField {
            width,
            height,
            resolution,
            origin_x: origin.0,
            origin_y: origin.1,
            max_dist,
            dist,
        }
    }

    /// Distance (m) from world point (x, y) to the nearest occupied cell; `max_dist` off the map.
    #[inline]
    pub fn distance(&self, x: f64, y: f64) -> f64 {
        let fi = ((x - self.origin_x) / self.resolution).floor();
        let fj = ((y - self.origin_y) / self.resolution).floor();
        if fi < 0.0 || fj < 0.0 || fi >= self.width as f64 || fj >= self.height as f64 {
            return self.max_dist;
        }
        self.dist[fj as usize * self.width + fi as usize] as f64
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.dist.len() * std::mem::size_of::<f32>()
    }

    /// amcl's `LikelihoodFieldModel` weight factor of the scan at `pose`: 1 + Σ pz³ over the
    /// subsampled beams with a return, pz = z_hit·exp(−d²/2σ²) + z_rand/range_max. (amcl
    /// sums cubes rather than multiplying the beams' likelihoods, an ad-hoc choice that keeps
    /// the filter from collapsing on correlated beams; this follows it.)
    pub fn weigh(&self, scan: &ScanView<'_>, pose: &Pose2, m: &BeamModel) -> f64 {
        let beams = scan.beams();
        if beams.is_empty() {
            return 1.0;
        }
        let range_max = f64::from(scan.range_max).max(1e-3);
        let z_rand = m.z_rand / range_max;
        let denom = 2.0 * m.sigma_hit * m.sigma_hit;
        let step = if m.max_beams <= 1 {
            beams.len()
        } else {
            ((beams.len() - 1) / (m.max_beams - 1)).max(1)
        };
        let (s, c) = pose.theta.sin_cos();
        let mut p = 1.0;
        for b in beams.iter().step_by(step) {
            if !b.hit {
                continue;
            }
            let (bx, by) = scan.end_point(b);
            let (bx, by) = (f64::from(bx), f64::from(by));
            let (x, y) = (pose.x + c * bx - s * by, pose.y + s * bx + c * by);
            let d = self.distance(x, y);
            let pz = m.z_hit * (-(d * d) / denom).exp() + z_rand;
            p += pz * pz * pz;
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_are_euclidean_and_capped() {
        let (w, h) = (40, 30);
        let mut occ = vec![false; w * h];
        occ[10 * w + 5] = true;
        occ[25 * w + 30] = true;
        let f = LikelihoodField::new(w, h, 0.1, (-1.0, -2.0), &occ, 1.5);
        for j in 0..h {
            for i in 0..w {
                let brute = [(5.0, 10.0), (30.0, 25.0)]
                    .iter()
                    .map(|(a, b): &(f64, f64)| {
                        ((i as f64 - a).powi(2) + (j as f64 - b).powi(2)).sqrt()
                    })
                    .fold(f64::INFINITY, f64::min)
                    * 0.1;
                let got = f.distance(-1.0 + (i as f64 + 0.5) * 0.1, -2.0 + (j as f64 + 0.5) * 0.1);
                assert!(
                    (got - brute.min(1.5)).abs() < 1e-5,
                    "({i}, {j}): {got} vs {brute}"
                );
            }
        }
        assert_eq!(f.distance(-5.0, 0.0), 1.5, "off the map");
        // No occupied cell at all: everything is as far as it gets.
        let empty = LikelihoodField::new(5, 5, 0.1, (0.0, 0.0), &[false; 25], 2.0);
        assert_eq!(empty.distance(0.25, 0.25), 2.0);
    }
}
