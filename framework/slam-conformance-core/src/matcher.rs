//! Checks of a scan matcher: it corrects perturbed guesses on a map built at the true poses,
//! answers identically for identical input, matches a prepared map as it matches the grid (as
//! a loop closure's step, `ScanMatcher::prepare` / `match_cloud`), and survives degenerate
//! input.

use slam_core::grid::TiledGrid;
use slam_core::stages::{CloudPoint, MatchContext, ScanMatcher};
use slam_core::{Pose2, Scan, Stage, StageKind, normalize_angle};

use crate::report::{Check, no_panic};
use crate::world::{Drive, office, true_map};
use crate::{Plugins, build, cells_for};

/// Map resolution of the checks, metres (the default of the framework's map stores).
const RESOLUTION: f64 = 0.05;

/// Guesses the matcher must correct: (dx, dy, dθ) added to the true pose. Within the search
/// range of any local matcher (5 cm / 2° steps of the reference systems' windows).
const PERTURBATIONS: [(f64, f64, f64); 4] = [
    (0.06, -0.04, 0.03),
    (-0.05, 0.05, -0.03),
    (0.04, 0.06, 0.02),
    (-0.06, -0.03, -0.02),
];

/// Scans matched (of the first 60 of the drive, which build the map).
const TEST_SCANS: [usize; 4] = [20, 30, 40, 50];

/// Position error plus heading error weighted 0.5 m/rad.
fn pose_error(a: &Pose2, b: &Pose2) -> f64 {
    (a.x - b.x).hypot(a.y - b.y) + 0.5 * normalize_angle(a.theta - b.theta).abs()
}

fn matcher(plugins: &dyn Plugins, name: &str, seed: u64) -> Result<Box<dyn ScanMatcher>, String> {
    match build(plugins, StageKind::ScanMatcher, name, seed)? {
        Stage::ScanMatcher(m) => Ok(m),
        _ => Err("not a scan matcher".into()),
    }
}

pub(crate) fn checks(plugins: &dyn Plugins, name: &str) -> Vec<Check> {
    let mut out = Vec::new();
    let m = match matcher(plugins, name, 1) {
        Ok(m) => m,
        Err(e) => return vec![Check::fail("builds", e)],
    };
    let layers = match no_panic(|| m.required_layers()) {
        Ok(l) => l,
        Err(e) => return vec![Check::fail("declares its layers", e)],
    };
    let Some((cells_name, cells)) = cells_for(plugins, &layers) else {
        out.push(Check::skip(
            "corrects perturbed guesses",
            format!(
                "no registered cell model provides the layers it reads ({})",
                layers.join(", ")
            ),
        ));
        return out;
    };
    let drive = office(60, false, 0);
    let grid = match true_map(&*cells, &drive, 0..60, RESOLUTION) {
        Ok(g) => g,
        Err(e) => {
            out.push(Check::skip(
                "corrects perturbed guesses",
                format!("cell model `{cells_name}` failed to build the map: {e}"),
            ));
            return out;
        }
    };
    out.push(corrects_guesses(&*m, &drive, &grid, &cells_name));
    out.push(deterministic(plugins, name, &*m, &drive, &grid));
    out.push(prepared_as_grid(&*m, &drive, &grid));
    out.push(degenerate_input(
        &*m,
        &drive,
        &grid,
        &cells.layout().defaults,
    ));
    out
}

fn corrects_guesses(m: &dyn ScanMatcher, drive: &Drive, grid: &TiledGrid, cells: &str) -> Check {
    const NAME: &str = "corrects perturbed guesses";
    let view = grid.view();
    let (mut before, mut after, mut worst) = (0.0, 0.0, 0.0f64);
    for (&k, &(dx, dy, dt)) in TEST_SCANS.iter().zip(&PERTURBATIONS) {
        let truth = drive.truth[k].pose;
        let guess = Pose2::new(truth.x + dx, truth.y + dy, truth.theta + dt);
        let s = drive.scan(k).clone();
        let ctx = MatchContext {
            step: k as u64,
            hypothesis: 0,
        };
        let r = match no_panic(|| m.match_scan(&s.view(), &view, &guess, &ctx)) {
            Ok(Ok(r)) => r,
            Ok(Err(e)) => return Check::fail(NAME, format!("scan {k}: error: {e}")),
            Err(p) => return Check::fail(NAME, format!("scan {k}: {p}")),
        };
        if !r.pose.is_finite() {
            return Check::fail(NAME, format!("scan {k}: non-finite pose"));
        }
        let e = pose_error(&r.pose, &truth);
        before += pose_error(&guess, &truth);
        after += e;
        worst = worst.max(e);
    }
    let n = TEST_SCANS.len() as f64;
    let (before, after) = (before / n, after / n);
    Check::expect(
        NAME,
        after <= 0.5 * before,
        format!(
            "mean error {before:.3} → {after:.3} (worst {worst:.3}; m + 0.5 m/rad; map of 60 \
             true-pose scans by `{cells}`; must at least halve)"
        ),
    )
}

fn deterministic(
    plugins: &dyn Plugins,
    name: &str,
    m: &dyn ScanMatcher,
    drive: &Drive,
    grid: &TiledGrid,
) -> Check {
    const NAME: &str = "same input, same answer";
    let view = grid.view();
    let k = TEST_SCANS[0];
    let (dx, dy, dt) = PERTURBATIONS[0];
    let t = drive.truth[k].pose;
    let guess = Pose2::new(t.x + dx, t.y + dy, t.theta + dt);
    let s = drive.scan(k).clone();
    let ctx = MatchContext {
        step: 7,
        hypothesis: 3,
    };
    let again = match matcher(plugins, name, 1) {
        Ok(m) => m,
        Err(e) => return Check::fail(NAME, e),
    };
    let answers: Vec<_> = [m, &*again, m]
        .iter()
        .map(|m| no_panic(|| m.match_scan(&s.view(), &view, &guess, &ctx)))
        .collect();
    let bits = |a: &Result<slam_core::Result<slam_core::stages::MatchResult>, String>| match a {
        Ok(Ok(r)) => Some([r.pose.x, r.pose.y, r.pose.theta, r.score].map(f64::to_bits)),
        _ => None,
    };
    let b: Vec<_> = answers.iter().map(bits).collect();
    match (&b[0], &b[1], &b[2]) {
        (Some(x), Some(y), Some(z)) if x == y && y == z => Check::pass(
            NAME,
            "three matches (same instance twice, a new one with the same seed) agree bit for bit",
        ),
        (Some(_), Some(_), Some(_)) => Check::fail(
            NAME,
            "repeated matches of the same scan, guess, map and context differ",
        ),
        _ => Check::fail(NAME, "a repeated match failed"),
    }
}

/// As a loop closure calls a step: the scan's hits as a cloud, matched against the map once
/// with what `prepare` made of it and once without; the two answers must agree bit for bit.
fn prepared_as_grid(m: &dyn ScanMatcher, drive: &Drive, grid: &TiledGrid) -> Check {
    const NAME: &str = "a prepared map matches as the grid";
    let view = grid.view();
    let k = TEST_SCANS[1];
    let (dx, dy, dt) = PERTURBATIONS[1];
    let t = drive.truth[k].pose;
    let guess = Pose2::new(t.x + dx, t.y + dy, t.theta + dt);
    let s = drive.scan(k).clone();
    let sv = s.view();
    let cloud: Vec<CloudPoint> = sv
        .hits()
        .map(|b| {
            let (x, y) = sv.end_point(b);
            CloudPoint {
                x: x as f64,
                y: y as f64,
            }
        })
        .collect();
    let ctx = MatchContext {
        step: 11,
        hypothesis: 2,
    };
    let prepared = match no_panic(|| m.prepare(&view)) {
        Ok(Ok(p)) => p,
        Ok(Err(e)) => return Check::fail(NAME, format!("prepare: error: {e}")),
        Err(p) => return Check::fail(NAME, format!("prepare: {p}")),
    };
    let answer = |p| match no_panic(|| m.match_cloud(&cloud, &view, p, &guess, &ctx)) {
        Ok(Ok(r)) => Ok([r.pose.x, r.pose.y, r.pose.theta, r.score].map(f64::to_bits)),
        Ok(Err(e)) => Err(format!("error: {e}")),
        Err(p) => Err(p),
    };
    let unprepared = match answer(None) {
        Ok(a) => a,
        Err(e) => return Check::fail(NAME, format!("match_cloud on the grid: {e}")),
    };
    let Some(prepared) = prepared else {
        return Check::pass(
            NAME,
            "prepares nothing (match_cloud reads the grid); a loop closure may run it",
        );
    };
    match answer(Some(&prepared)) {
        Ok(a) if a == unprepared => Check::pass(
            NAME,
            format!(
                "pose and score bit for bit, with a precomputation of {} bytes",
                prepared.bytes()
            ),
        ),
        Ok(_) => Check::fail(
            NAME,
            "match_cloud against the prepared map differs from match_cloud against the grid: a loop closure's constraints would depend on when a map was prepared",
        ),
        Err(e) => Check::fail(NAME, format!("match_cloud on the prepared map: {e}")),
    }
}

fn degenerate_input(
    m: &dyn ScanMatcher,
    drive: &Drive,
    grid: &TiledGrid,
    defaults: &[f32],
) -> Check {
    const NAME: &str = "survives degenerate input";
    let view = grid.view();
    let k = TEST_SCANS[0];
    let truth = drive.truth[k].pose;
    let r = &drive.readings[k];
    let ctx = MatchContext {
        step: 0,
        hypothesis: 0,
    };
    // Every beam a no-return: nothing to match.
    let blank = vec![r.range_max; r.ranges.len()];
    let (no_hits, _) = Scan::from_readings(
        r.stamp,
        k as u64,
        &drive.laser_offset,
        r.angle_min,
        r.angle_increment,
        r.range_min,
        r.range_max,
        &blank,
    );
    let empty = TiledGrid::new(RESOLUTION, defaults.to_vec());
    let s = drive.scan(k).clone();
    let nan = Pose2::new(f64::NAN, truth.y, truth.theta);
    let cases: [(&str, _, _, Pose2); 3] = [
        ("a scan without hits", no_hits.view(), view, truth),
        ("an empty map", s.view(), empty.view(), truth),
        ("a NaN guess", s.view(), view, nan),
    ];
    let mut notes = Vec::new();
    for (what, sv, gv, guess) in cases {
        match no_panic(|| m.match_scan(&sv, &gv, &guess, &ctx)) {
            Err(p) => return Check::fail(NAME, format!("{what}: {p}")),
            Ok(Err(e)) => notes.push(format!("{what}: error ({e})")),
            Ok(Ok(r)) if what != "a NaN guess" && !r.pose.is_finite() => {
                return Check::fail(NAME, format!("{what}: non-finite pose without an error"));
            }
            Ok(Ok(_)) => notes.push(format!("{what}: ok")),
        }
    }
    Check::pass(NAME, notes.join("; "))
}
