//! Cartographer's `RealTimeCorrelativeScanMatcher2D`: an exhaustive search over a small
//! window, every candidate scored by the mean cell probability of its points and penalised
//! for its distance from the guess.

use slam_core::grid::GridView;
use slam_core::{Pose2, normalize_angle};

use crate::dense::{DenseWindow, PADDING, floor_i32};
use crate::filter::Point;

/// Angular step of a correlative search: the rotation that moves the farthest point by one
/// cell, with Cartographer's safety margin (`SearchParameters`).
pub fn angular_step(points: &[Point], resolution: f64) -> f64 {
    let max_range = points
        .iter()
        .map(|p| p.0.hypot(p.1))
        .fold(resolution, f64::max);
    (1.0 - 1e-3) * (1.0 - resolution * resolution / (2.0 * max_range * max_range)).acos()
}

/// Options of the real-time correlative search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CorrelativeOptions {
    pub linear_search_window: f64,
    pub angular_search_window: f64,
    pub translation_delta_cost_weight: f64,
    pub rotation_delta_cost_weight: f64,
    pub unknown_probability: f32,
}

/// The best candidate pose and its (penalised) score, and how many candidates were scored.
///
/// As `RealTimeCorrelativeScanMatcher2D`: the scan is rotated and discretised once per angle
/// (`GenerateRotatedScans`, `DiscretizeScans`), and every (angle, x offset, y offset)
/// candidate is the sum of the dense window's probabilities at the discretised points shifted
/// by whole cells; the penalty then multiplies the mean.
pub fn correlative_search(
    points: &[Point],
    grid: &GridView<'_>,
    initial: &Pose2,
    o: &CorrelativeOptions,
) -> (Pose2, f64, u32) {
    let mut best = (*initial, f64::NEG_INFINITY);
    let evaluations = score_window(points, grid, initial, o, |_, pose, mean, penalty| {
        // The penalty factor exp(−p) is at most 1, so the rounded score mean·exp(−p) is at
        // most the mean: a mean that does not beat the best cannot either, and its exp is
        // not computed (the same best, bit for bit).
        if mean > best.1 {
            let score = mean * (-penalty()).exp();
            if score > best.1 {
                best = (pose(), score);
            }
        }
    });
    if evaluations == 0 {
        return (*initial, 0.0, 0);
    }
    (best.0, best.1, evaluations)
}

/// Window scales of [`correlative_search_near`], smallest first: the initial pose alone,
/// then 1/64 of the window up to the whole (as `branch_and_bound::search_bnb_nearest`).
const NEAR_SCALES: [f64; 8] = [
    0.0,
    1.0 / 64.0,
    1.0 / 32.0,
    1.0 / 16.0,
    0.125,
    0.25,
    0.5,
    1.0,
];

/// [`correlative_search`] for a matcher that trusts its guess on near ties: among the
/// candidates that score within `tolerance` of the best, the best of the smallest window
/// around `initial` that holds one, the window scaled by 0 (the initial pose alone), 1/64,
/// 1/32, …, 1/2, 1 (linear and angular alike, in whole cells and angular steps, rounded up).
/// Ties within it go to the first candidate, as in [`correlative_search`]; with `tolerance`
/// 0 only exact ties of the best score move towards `initial`.
pub fn correlative_search_near(
    points: &[Point],
    grid: &GridView<'_>,
    initial: &Pose2,
    o: &CorrelativeOptions,
    tolerance: f64,
) -> (Pose2, f64, u32) {
    let tolerance = tolerance.max(0.0);
    let Some((step, n_ang, n_lin)) = window_of(points, grid.resolution(), o) else {
        return (*initial, 0.0, 0);
    };
    let limits: Vec<(i32, i32)> = NEAR_SCALES
        .iter()
        .map(|f| {
            (
                ((f * o.angular_search_window / step).ceil() as i32).min(n_ang),
                ((f * o.linear_search_window / grid.resolution()).ceil() as i32).min(n_lin),
            )
        })
        .collect();
    // The best candidate first reached at each scale (inside its window, outside the ones
    // before), and the best overall.
    let mut by_scale: Vec<(Pose2, f64)> = vec![(*initial, f64::NEG_INFINITY); NEAR_SCALES.len()];
    let mut top = f64::NEG_INFINITY;
    let evaluations = score_window(
        points,
        grid,
        initial,
        o,
        |(k, dx, dy), pose, mean, penalty| {
            let score = mean * (-penalty()).exp();
            top = top.max(score);
            let j = limits
                .iter()
                .position(|&(a, l)| k.abs() <= a && dx.abs() <= l && dy.abs() <= l)
                .unwrap_or(NEAR_SCALES.len() - 1);
            if score > by_scale[j].1 {
                by_scale[j] = (pose(), score);
            }
        },
    );
    let mut best = (*initial, f64::NEG_INFINITY);
    for &(pose, score) in &by_scale {
        if score > best.1 {
            best = (pose, score);
        }
        if best.1 >= top - tolerance {
            break;
        }
    }
    (best.0, best.1, evaluations)
}

/// The angular step and the window's half-widths in steps and cells; None without points.
fn window_of(points: &[Point], res: f64, o: &CorrelativeOptions) -> Option<(f64, i32, i32)> {
    if points.is_empty() {
        return None;
    }
    let step = angular_step(points, res);
    let n_ang = (o.angular_search_window / step).ceil() as i32;
    let n_lin = (o.linear_search_window / res).ceil() as i32;
    Some((step, n_ang, n_lin))
}

/// Scores every candidate of the window: `visit((k, dx, dy), pose, mean, penalty)` in
/// (rotation, y, x) order, with the candidate's mean probability; its score is
/// `mean · exp(−penalty())`, `pose()` builds its pose. Returns the number of candidates.
fn score_window(
    points: &[Point],
    grid: &GridView<'_>,
    initial: &Pose2,
    o: &CorrelativeOptions,
    mut visit: impl FnMut((i32, i32, i32), &dyn Fn() -> Pose2, f64, &dyn Fn() -> f64),
) -> u32 {
    let res = grid.resolution();
    let Some((step, n_ang, n_lin)) = window_of(points, res, o) else {
        return 0;
    };
    let side = (2 * n_lin + 1) as usize;
    // Discretised scans, one per angle.
    let n_scans = (2 * n_ang + 1) as usize;
    let mut cells: Vec<[i32; 2]> = vec![[0; 2]; points.len() * n_scans];
    let (mut bx0, mut by0, mut bx1, mut by1) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
    let fast = simd::usable(points, initial, res);
    for (scan, k) in (-n_ang..=n_ang).enumerate() {
        let (s, c) = (initial.theta + k as f64 * step).sin_cos();
        let out = &mut cells[scan * points.len()..(scan + 1) * points.len()];
        let b = if fast {
            // SAFETY: `usable` is true only where the CPU has AVX2 and every coordinate is
            // finite and far inside i32 (what `discretize_avx2` requires).
            unsafe { simd::discretize_avx2(points, initial, s, c, res, out) }
        } else {
            discretize(points, initial, s, c, res, out)
        };
        (bx0, by0, bx1, by1) = (bx0.min(b[0]), by0.min(b[1]), bx1.max(b[2]), by1.max(b[3]));
    }
    // The window: every shifted point, clipped to the written part of the grid (beyond it
    // every cell reads as unknown).
    let (mut x0, mut y0, mut x1, mut y1) =
        (bx0 - n_lin, by0 - n_lin, bx1 + n_lin + 1, by1 + n_lin + 1);
    if let Some((wx0, wy0, wx1, wy1)) = grid.written_bounds() {
        (x0, y0, x1, y1) = (x0.max(wx0), y0.max(wy0), x1.min(wx1), y1.min(wy1));
    } else {
        (x1, y1) = (x0, y0);
    }
    let window = DenseWindow::new(grid, o.unknown_probability, x0, y0, x1, y1);
    let mut evaluations = 0u32;
    let mut sums = vec![0.0f32; side * side];
    // Translation part of the penalty, per offset.
    let translation_penalty: Vec<f64> = (-n_lin..=n_lin)
        .flat_map(|dy| {
            (-n_lin..=n_lin).map(move |dx| {
                (dx as f64 * res).hypot(dy as f64 * res) * o.translation_delta_cost_weight
            })
        })
        .collect();
    let avx2 = simd::has_avx2();
    for (scan, k) in (-n_ang..=n_ang).enumerate() {
        let dth = k as f64 * step;
        let scan_cells = &cells[scan * points.len()..(scan + 1) * points.len()];
        match side {
            // SAFETY: `avx2` says the CPU has AVX2.
            5 if avx2 => unsafe { simd::offset_sums_5_avx2(&window, scan_cells, &mut sums) },
            1 => offset_sums::<1>(&window, scan_cells, &mut sums),
            3 => offset_sums::<3>(&window, scan_cells, &mut sums),
            5 => offset_sums::<5>(&window, scan_cells, &mut sums),
            7 => offset_sums::<7>(&window, scan_cells, &mut sums),
            _ => offset_sums_any(&window, scan_cells, side, &mut sums),
        }
        let rotation_penalty = dth.abs() * o.rotation_delta_cost_weight;
        for (j, dy) in (-n_lin..=n_lin).enumerate() {
            for (i, dx) in (-n_lin..=n_lin).enumerate() {
                evaluations += 1;
                let (tx, ty) = (dx as f64 * res, dy as f64 * res);
                let penalty = || (translation_penalty[j * side + i] + rotation_penalty).powi(2);
                let mean = sums[j * side + i] as f64 / points.len() as f64;
                let pose = || {
                    Pose2::new(
                        initial.x + tx,
                        initial.y + ty,
                        normalize_angle(initial.theta + dth),
                    )
                };
                visit((k, dx, dy), &pose, mean, &penalty);
            }
        }
    }
    evaluations
}

/// The cells of `points` rotated by (`s`, `c`) = sin, cos and moved to `initial`, into `out`;
/// returns their bounding box (min x, min y, max x, max y).
fn discretize(
    points: &[Point],
    initial: &Pose2,
    s: f64,
    c: f64,
    res: f64,
    out: &mut [[i32; 2]],
) -> [i32; 4] {
    let mut b = [i32::MAX, i32::MAX, i32::MIN, i32::MIN];
    for (&(px, py), o) in points.iter().zip(out) {
        let cx = floor_i32((initial.x + c * px - s * py) / res);
        let cy = floor_i32((initial.y + s * px + c * py) / res);
        b = [b[0].min(cx), b[1].min(cy), b[2].max(cx), b[3].max(cy)];
        *o = [cx, cy];
    }
    b
}

/// Sums over the points of the window at every offset of an `S` × `S` square whose corner
/// (offset −(S−1)/2 in x and y) is the point's cell, into `sums` (row-major, y then x).
/// Eight lanes cover a row (S ≤ 8), so a point's row is one short vector add into
/// accumulators held in registers; the window's padding keeps the last row's load in bounds.
#[inline(always)]
fn offset_sums<const S: usize>(window: &DenseWindow, cells: &[[i32; 2]], sums: &mut [f32]) {
    const LANES: usize = PADDING;
    let half = (S / 2) as i32;
    let (w, h) = (window.w, window.h);
    let mut lanes = [[0.0f32; LANES]; S];
    let mut edge = [[0.0f32; S]; S];
    for &[cx, cy] in cells {
        let (lx, ly) = (cx - half - window.x0, cy - half - window.y0);
        if lx >= 0 && ly >= 0 && lx as usize + S <= w && ly as usize + S <= h {
            let base = ly as usize * w + lx as usize;
            for (j, acc) in lanes.iter_mut().enumerate() {
                let at = base + j * w;
                let row: &[f32; LANES] = window.cells[at..at + LANES]
                    .try_into()
                    .expect("eight lanes");
                for (a, v) in acc.iter_mut().zip(row) {
                    *a += v;
                }
            }
        } else {
            for (j, row) in edge.iter_mut().enumerate() {
                for (i, e) in row.iter_mut().enumerate() {
                    *e += window.get(cx - half + i as i32, cy - half + j as i32);
                }
            }
        }
    }
    for (j, (acc, e)) in lanes.iter().zip(&edge).enumerate() {
        for i in 0..S {
            sums[j * S + i] = acc[i] + e[i];
        }
    }
}

/// [`offset_sums`] for any square side.
fn offset_sums_any(window: &DenseWindow, cells: &[[i32; 2]], side: usize, sums: &mut [f32]) {
    let half = (side / 2) as i32;
    sums.iter_mut().for_each(|s| *s = 0.0);
    for &[cx, cy] in cells {
        for j in 0..side {
            for i in 0..side {
                sums[j * side + i] += window.get(cx - half + i as i32, cy - half + j as i32);
            }
        }
    }
}

/// AVX2 builds of the discretisation and of the 5 × 5 offset sums (Cartographer's window:
/// 0.1 m at 5 cm), chosen at run time: the same IEEE operations in the same order as
/// [`discretize`] and [`offset_sums`], four points or eight cells per instruction, so the
/// same cells and the same sums bit for bit (tests below).
mod simd {
    use super::{DenseWindow, Point, Pose2, discretize};

    /// Coordinates (in cells) below this are far inside i32, so truncation needs no
    /// saturation and `floor` then truncation is [`super::floor_i32`].
    const LIMIT: f64 = (1u64 << 30) as f64;

    pub fn has_avx2() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx2")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    /// Whether [`discretize_avx2`] may run on these inputs: AVX2, finite coordinates, and
    /// every rotated point's cell coordinate below [`LIMIT`] in magnitude.
    pub fn usable(points: &[Point], initial: &Pose2, res: f64) -> bool {
        if !(has_avx2() && res.is_finite() && res > 0.0) {
            return false;
        }
        // `f64::max` passes NaN over, so finiteness is checked on its own.
        let finite = initial.x.is_finite()
            && initial.y.is_finite()
            && points.iter().all(|p| p.0.is_finite() && p.1.is_finite());
        let reach = points
            .iter()
            .map(|p| p.0.abs() + p.1.abs())
            .fold(0.0f64, f64::max);
        // |x + c·px − s·py| ≤ |x| + |px| + |py|, with a cell's margin for rounding.
        let far = (initial.x.abs().max(initial.y.abs()) + reach) / res + 1.0;
        finite && far < LIMIT
    }

    /// [`discretize`] four points at a time.
    ///
    /// # Safety
    /// The CPU must have AVX2, and [`usable`] must hold for `points`, `initial` and `res`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub unsafe fn discretize_avx2(
        points: &[Point],
        initial: &Pose2,
        s: f64,
        c: f64,
        res: f64,
        out: &mut [[i32; 2]],
    ) -> [i32; 4] {
        use std::arch::x86_64::*;
        let n = points.len().min(out.len());
        let quads = n / 4;
        let (ix, iy) = (_mm256_set1_pd(initial.x), _mm256_set1_pd(initial.y));
        let (sv, cv, rv) = (_mm256_set1_pd(s), _mm256_set1_pd(c), _mm256_set1_pd(res));
        let (mut lo, mut hi) = (_mm_set1_epi32(i32::MAX), _mm_set1_epi32(i32::MIN));
        for q in 0..quads {
            let p = &points[4 * q..4 * q + 4];
            let px = _mm256_setr_pd(p[0].0, p[1].0, p[2].0, p[3].0);
            let py = _mm256_setr_pd(p[0].1, p[1].1, p[2].1, p[3].1);
            // (x + c·px) − s·py and (y + s·px) + c·py: the scalar order, no fused operation.
            let x = _mm256_sub_pd(
                _mm256_add_pd(ix, _mm256_mul_pd(cv, px)),
                _mm256_mul_pd(sv, py),
            );
            let y = _mm256_add_pd(
                _mm256_add_pd(iy, _mm256_mul_pd(sv, px)),
                _mm256_mul_pd(cv, py),
            );
            let cx = _mm256_cvttpd_epi32(_mm256_floor_pd(_mm256_div_pd(x, rv)));
            let cy = _mm256_cvttpd_epi32(_mm256_floor_pd(_mm256_div_pd(y, rv)));
            let xy = _mm_unpacklo_epi32(cx, cy);
            let xy_hi = _mm_unpackhi_epi32(cx, cy);
            // SAFETY: `out` holds 4q + 4 ≤ n pairs of i32, 32 contiguous bytes from 4q.
            unsafe {
                let dst = out.as_mut_ptr().add(4 * q) as *mut __m128i;
                _mm_storeu_si128(dst, xy);
                _mm_storeu_si128(dst.add(1), xy_hi);
            }
            // Lanes 0, 2 of `xy` are x, 1, 3 are y; likewise `xy_hi`.
            lo = _mm_min_epi32(lo, _mm_min_epi32(xy, xy_hi));
            hi = _mm_max_epi32(hi, _mm_max_epi32(xy, xy_hi));
        }
        let (mut l, mut h) = ([0i32; 4], [0i32; 4]);
        // SAFETY: four i32 each.
        unsafe {
            _mm_storeu_si128(l.as_mut_ptr() as *mut __m128i, lo);
            _mm_storeu_si128(h.as_mut_ptr() as *mut __m128i, hi);
        }
        let t = discretize(
            &points[4 * quads..n],
            initial,
            s,
            c,
            res,
            &mut out[4 * quads..n],
        );
        [
            l[0].min(l[2]).min(t[0]),
            l[1].min(l[3]).min(t[1]),
            h[0].max(h[2]).max(t[2]),
            h[1].max(h[3]).max(t[3]),
        ]
    }

    #[cfg(not(target_arch = "x86_64"))]
    pub unsafe fn discretize_avx2(
        points: &[Point],
        initial: &Pose2,
        s: f64,
        c: f64,
        res: f64,
        out: &mut [[i32; 2]],
    ) -> [i32; 4] {
        discretize(points, initial, s, c, res, out)
    }

    /// [`offset_sums`] for a 5 × 5 square: a row of eight lanes is one 256-bit load and add,
    /// the five rows' accumulators held in registers (the compiler's build of the generic
    /// loop spilled them), each lane summed in the point order as there.
    ///
    /// # Safety
    /// The CPU must have AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub unsafe fn offset_sums_5_avx2(window: &DenseWindow, cells: &[[i32; 2]], sums: &mut [f32]) {
        use std::arch::x86_64::*;
        const S: usize = 5;
        let (w, h) = (window.w, window.h);
        assert!(
            window.cells.len() >= w * h + super::PADDING,
            "window without its padding"
        );
        let mut acc = [_mm256_setzero_ps(); S];
        let mut edge = [[0.0f32; S]; S];
        let ptr = window.cells.as_ptr();
        for &[cx, cy] in cells {
            let (lx, ly) = (cx - 2 - window.x0, cy - 2 - window.y0);
            if lx >= 0 && ly >= 0 && lx as usize + S <= w && ly as usize + S <= h {
                let base = ly as usize * w + lx as usize;
                for (j, a) in acc.iter_mut().enumerate() {
                    // SAFETY: row ly + j < h starts at base + j·w; its eight cells end before
                    // w·h + PADDING, the window's length.
                    *a = _mm256_add_ps(*a, unsafe { _mm256_loadu_ps(ptr.add(base + j * w)) });
                }
            } else {
                for (j, row) in edge.iter_mut().enumerate() {
                    for (i, e) in row.iter_mut().enumerate() {
                        *e += window.get(cx - 2 + i as i32, cy - 2 + j as i32);
                    }
                }
            }
        }
        for (j, (a, e)) in acc.iter().zip(&edge).enumerate() {
            let mut lanes = [0.0f32; 8];
            // SAFETY: eight f32.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), *a) };
            for i in 0..S {
                sums[j * S + i] = lanes[i] + e[i];
            }
        }
    }

    #[cfg(not(target_arch = "x86_64"))]
    pub unsafe fn offset_sums_5_avx2(window: &DenseWindow, cells: &[[i32; 2]], sums: &mut [f32]) {
        super::offset_sums::<5>(window, cells, sums)
    }

    #[cfg(test)]
    mod tests {
        use super::super::offset_sums;
        use super::*;

        use crate::test_grids::unit_values;

        #[test]
        fn the_avx2_discretisation_gives_the_scalar_cells_and_box() {
            if !has_avx2() {
                eprintln!("no AVX2 on this CPU: nothing to compare");
                return;
            }
            let mut r = unit_values(7);
            for trial in 0..200 {
                // Lengths around the four-point groups, ranges to 40 m, cell edges hit exactly.
                let n = trial % 13;
                let mut points: Vec<Point> = (0..n)
                    .map(|_| ((r() - 0.5) * 80.0, (r() - 0.5) * 80.0))
                    .collect();
                if trial % 5 == 0 && n > 0 {
                    points[0] = (0.05 * (trial as f64), -0.1);
                }
                let initial = Pose2::new((r() - 0.5) * 200.0, (r() - 0.5) * 200.0, r() * 6.0);
                let res = [0.05, 0.1, 0.025][trial % 3];
                let (s, c) = (r() * 6.3).sin_cos();
                assert!(usable(&points, &initial, res));
                let mut a = vec![[0; 2]; n];
                let mut b = vec![[0; 2]; n];
                let ba = discretize(&points, &initial, s, c, res, &mut a);
                // SAFETY: AVX2 checked above, `usable` asserted.
                let bb = unsafe { discretize_avx2(&points, &initial, s, c, res, &mut b) };
                assert_eq!(a, b, "trial {trial}");
                assert_eq!(ba, bb, "trial {trial}");
            }
        }

        #[test]
        fn far_or_non_finite_inputs_take_the_scalar_path() {
            let p = [(1.0, 2.0)];
            assert!(!usable(&p, &Pose2::new(1e9, 0.0, 0.0), 0.05));
            assert!(!usable(&p, &Pose2::new(f64::NAN, 0.0, 0.0), 0.05));
            assert!(!usable(&[(f64::INFINITY, 0.0)], &Pose2::IDENTITY, 0.05));
            assert!(!usable(&p, &Pose2::IDENTITY, 0.0));
        }

        #[test]
        fn the_avx2_offset_sums_are_the_scalar_sums() {
            if !has_avx2() {
                eprintln!("no AVX2 on this CPU: nothing to compare");
                return;
            }
            let mut r = unit_values(11);
            let (w, h) = (37usize, 23usize);
            let mut cells: Vec<f32> = (0..w * h + crate::dense::PADDING)
                .map(|_| r() as f32)
                .collect();
            cells[5] = 0.1;
            let window = DenseWindow {
                x0: -4,
                y0: 3,
                w,
                h,
                cells,
                outside: 0.1,
            };
            // Points inside, on every edge and outside the window.
            let pts: Vec<[i32; 2]> = (0..400)
                .map(|_| [(r() * 50.0) as i32 - 10, (r() * 36.0) as i32 - 4])
                .collect();
            let (mut a, mut b) = (vec![0.0f32; 25], vec![0.0f32; 25]);
            offset_sums::<5>(&window, &pts, &mut a);
            // SAFETY: AVX2 checked above.
            unsafe { offset_sums_5_avx2(&window, &pts, &mut b) };
            assert_eq!(
                a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
        }
    }
}
