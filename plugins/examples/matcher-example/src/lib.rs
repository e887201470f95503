/*!
An example scan-matcher plugin written as a third party would write it: it depends only on
`slam-core`, and a separate cdylib crate (`matcher-example-dylib`) exports it for loading at
run time. The same code is linked statically in the host's tests, which check that both ways
give bit-identical results.

`example_window_search` scores every pose of a regular window around the guess by the mean
bilinear occupancy at the beam end points and keeps the best: simple, deterministic, slow.

`example_faulty` is a fault-injection plugin for the host's tests: on a chosen call it panics,
fails, returns a non-finite pose, aborts the process or never returns, so that tests can check
that each ends in one line naming the plugin and the right exit status (docs/reliability.md).
*/
use std::sync::atomic::{AtomicU64, Ordering};

use slam_core::capabilities::Capability;
use slam_core::grid::GridView;
use slam_core::stages::{MatchContext, MatchResult, ScanMatcher};
use slam_core::{
    PluginFactory, Pose2, Result, ScanView, SlamError, Stage, StageKind, factory, params,
};

params! {
    /// Parameters of the window search.
    pub struct WindowSearchParams {
        /// Half-width of the translation window, metres.
        window_xy: f64 = 0.1, range(0.0, 2.0);
        /// Half-width of the rotation window, radians.
        window_theta: f64 = 0.05, range(0.0, 3.2);
        /// Translation step, metres.
        step_xy: f64 = 0.02, range(0.001, 1.0);
        /// Rotation step, radians.
        step_theta: f64 = 0.01, range(0.0001, 1.0);
    }
}

/// Mean bilinear occupancy at the hit end points of `scan` placed at `pose`.
pub fn mean_occupancy(scan: &ScanView<'_>, map: &GridView<'_>, pose: &Pose2) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for b in scan.hits() {
        let (x, y) = scan.end_point(b);
        let (wx, wy) = pose.transform_point(x as f64, y as f64);
        sum += map.occupancy_bilinear(wx, wy);
        n += 1;
    }
    if n == 0 { 0.0 } else { sum / n as f64 }
}

pub struct WindowSearch {
    p: WindowSearchParams,
}

impl WindowSearch {
    pub fn new(p: WindowSearchParams) -> Self {
        WindowSearch { p }
    }
}

impl ScanMatcher for WindowSearch {
    fn match_scan(
        &self,
        scan: &ScanView<'_>,
        map: &GridView<'_>,
        guess: &Pose2,
        _ctx: &MatchContext,
    ) -> Result<MatchResult> {
        let initial = mean_occupancy(scan, map, guess);
        let (mut best, mut best_score, mut evals) = (*guess, initial, 1u32);
        let nxy = (self.p.window_xy / self.p.step_xy).round() as i32;
        let nth = (self.p.window_theta / self.p.step_theta).round() as i32;
        for it in -nth..=nth {
            for ix in -nxy..=nxy {
                for iy in -nxy..=nxy {
                    let cand = Pose2::new(
                        guess.x + ix as f64 * self.p.step_xy,
                        guess.y + iy as f64 * self.p.step_xy,
                        guess.theta + it as f64 * self.p.step_theta,
                    );
                    let s = mean_occupancy(scan, map, &cand);
                    evals += 1;
                    if s > best_score {
                        best_score = s;
                        best = cand;
                    }
                }
            }
        }
        Ok(MatchResult {
            pose: best,
            score: best_score,
            initial_score: initial,
            log_likelihood: 0.0,
            evaluations: evals,
        })
    }
}

params! {
    /// When the faulty matcher misbehaves.
    pub struct FaultyParams {
        /// Misbehave on this call (counting from 1).
        on_call: u64 = 3, range(1, 1_000_000_000);
        /// `panic`, `error`, `nan_pose` (a non-finite pose), `abort` (the process) or `hang`
        /// (never returns).
        mode: String = "panic".to_string(), one_of("panic", "error", "nan_pose", "abort", "hang");
    }
}

pub struct Faulty {
    p: FaultyParams,
    calls: AtomicU64,
}

impl ScanMatcher for Faulty {
    fn match_scan(
        &self,
        _scan: &ScanView<'_>,
        _map: &GridView<'_>,
        guess: &Pose2,
        _ctx: &MatchContext,
    ) -> Result<MatchResult> {
        let n = self.calls.fetch_add(1, Ordering::SeqCst) + 1;
        if n == self.p.on_call {
            match self.p.mode.as_str() {
                "panic" => panic!("deliberate fault on call {n}"),
                "abort" => std::process::abort(),
                "hang" => loop {
                    std::thread::sleep(std::time::Duration::from_secs(3600));
                },
                "nan_pose" => {
                    return Ok(MatchResult {
                        pose: Pose2::new(f64::NAN, guess.y, guess.theta),
                        score: 0.0,
                        initial_score: 0.0,
                        log_likelihood: 0.0,
                        evaluations: 0,
                    });
                }
                _ => return Err(SlamError::new(format!("deliberate error on call {n}"))),
            }
        }
        Ok(MatchResult {
            pose: *guess,
            score: 0.0,
            initial_score: 0.0,
            log_likelihood: 0.0,
            evaluations: 0,
        })
    }
}

/// The plugins of this crate.
pub fn plugins() -> Vec<Box<dyn PluginFactory>> {
    vec![
        factory::<WindowSearchParams>(
            StageKind::ScanMatcher,
            "example_window_search",
            env!("CARGO_PKG_VERSION"),
            "example: exhaustive window search on bilinear occupancy",
            |p, _seed| Ok(Stage::ScanMatcher(Box::new(WindowSearch::new(p)))),
        )
        .with_capabilities(&[(Capability::ReportsLikelihood, false)]),
        factory::<FaultyParams>(
            StageKind::ScanMatcher,
            "example_faulty",
            env!("CARGO_PKG_VERSION"),
            "fault injection for tests: panics, fails, returns NaN, aborts or hangs on a chosen call",
            |p, _seed| {
                Ok(Stage::ScanMatcher(Box::new(Faulty {
                    p,
                    calls: AtomicU64::new(0),
                })))
            },
        ),
        // The same faults with nothing to set, for `slam conformance`, which checks plugins
        // with their defaults.
        factory::<NoParams>(
            StageKind::ScanMatcher,
            "example_aborts",
            env!("CARGO_PKG_VERSION"),
            "fault injection for tests: aborts the process on its first call",
            |_, _seed| Ok(Stage::ScanMatcher(Box::new(Faulty::on_first_call("abort")))),
        ),
        factory::<NoParams>(
            StageKind::ScanMatcher,
            "example_hangs",
            env!("CARGO_PKG_VERSION"),
            "fault injection for tests: never returns from its first call",
            |_, _seed| Ok(Stage::ScanMatcher(Box::new(Faulty::on_first_call("hang")))),
        ),
    ]
}

params! {
    /// No parameters.
    pub struct NoParams {}
}

impl Faulty {
    fn on_first_call(mode: &str) -> Faulty {
        Faulty {
            p: FaultyParams {
                on_call: 1,
                mode: mode.to_owned(),
            },
            calls: AtomicU64::new(0),
        }
    }
}
