//! Checks of a fusion: without a match it maps at the prediction, its pose lies between the
//! prediction and the match, its quality is a weight in [0, 1], it answers identically for
//! identical input, and it survives degenerate input.

use slam_core::stages::{Fused, Fusion, MatchResult};
use slam_core::{Pose2, Stage, StageKind, normalize_angle};

use crate::report::{Check, no_panic, pose_bits};
use crate::{Plugins, build};

fn fusion(plugins: &dyn Plugins, name: &str) -> Result<Box<dyn Fusion>, String> {
    match build(plugins, StageKind::Fusion, name, 1)? {
        Stage::Fusion(f) => Ok(f),
        _ => unreachable!("build checks the kind"),
    }
}

fn matched(pose: Pose2, score: f64, initial: f64) -> MatchResult {
    MatchResult {
        pose,
        score,
        initial_score: initial,
        log_likelihood: -10.0 * (1.0 - score),
        evaluations: 100,
    }
}

/// (prediction, match) pairs: small and large corrections, a match that changed nothing, a
/// heading across ±π, a poor score.
fn cases() -> Vec<(Pose2, MatchResult)> {
    let p = Pose2::new(1.0, -2.0, 0.3);
    vec![
        (p, matched(Pose2::new(1.03, -1.98, 0.32), 0.8, 0.6)),
        (p, matched(Pose2::new(1.4, -2.3, 0.1), 0.7, 0.2)),
        (p, matched(p, 0.5, 0.5)),
        (
            Pose2::new(-3.0, 4.0, 3.1),
            matched(Pose2::new(-3.05, 4.02, -3.12), 0.9, 0.7),
        ),
        (p, matched(Pose2::new(0.98, -2.01, 0.29), 0.05, 0.04)),
    ]
}

pub(crate) fn checks(plugins: &dyn Plugins, name: &str) -> Vec<Check> {
    let f = match fusion(plugins, name) {
        Ok(f) => f,
        Err(e) => return vec![Check::fail("builds", e)],
    };
    vec![
        no_match_is_prediction(&*f),
        between(&*f),
        deterministic(plugins, name, &*f),
        degenerate_input(&*f),
    ]
}

fn fuse(f: &dyn Fusion, p: &Pose2, m: Option<&MatchResult>) -> Result<Fused, String> {
    match no_panic(|| f.fuse(p, m)) {
        Ok(Ok(r)) => Ok(r),
        Ok(Err(e)) => Err(format!("error: {e}")),
        Err(e) => Err(e),
    }
}

fn quality_ok(q: f32) -> bool {
    (0.0..=1.0).contains(&q)
}

fn no_match_is_prediction(f: &dyn Fusion) -> Check {
    const NAME: &str = "no match: the prediction";
    for p in [
        Pose2::new(1.0, -2.0, 0.3),
        Pose2::IDENTITY,
        Pose2::new(-40.0, 12.5, -3.1),
    ] {
        let r = match fuse(f, &p, None) {
            Ok(r) => r,
            Err(e) => return Check::fail(NAME, format!("at {p:?}: {e}")),
        };
        if pose_bits(&r.pose) != pose_bits(&p) {
            return Check::fail(
                NAME,
                format!(
                    "without a match (the first scan) it mapped at {:?}, not at the prediction \
                     {p:?}: the map would start where the robot is not",
                    r.pose
                ),
            );
        }
        if !quality_ok(r.quality) {
            return Check::fail(NAME, format!("quality {} is not in [0, 1]", r.quality));
        }
    }
    Check::pass(
        NAME,
        "three predictions without a match come back bit for bit, with a quality in [0, 1]",
    )
}

fn between(f: &dyn Fusion) -> Check {
    const NAME: &str = "between prediction and match";
    let mut worst: f64 = 0.0;
    for (i, (p, m)) in cases().iter().enumerate() {
        let r = match fuse(f, p, Some(m)) {
            Ok(r) => r,
            Err(e) => return Check::fail(NAME, format!("case {i}: {e}")),
        };
        if !r.pose.is_finite() || !quality_ok(r.quality) {
            return Check::fail(
                NAME,
                format!(
                    "case {i}: pose {:?}, quality {}: not a finite pose and a quality in [0, 1]",
                    r.pose, r.quality
                ),
            );
        }
        // Position inside the lens of points no farther from either end than the ends are
        // from each other; heading inside the shorter arc between the two.
        let d = |a: &Pose2, b: &Pose2| (a.x - b.x).hypot(a.y - b.y);
        let span = d(p, &m.pose);
        let (to_p, to_m) = (d(&r.pose, p), d(&r.pose, &m.pose));
        let arc = normalize_angle(m.pose.theta - p.theta);
        let along = normalize_angle(r.pose.theta - p.theta);
        let on_arc = if arc >= 0.0 {
            (-1e-9..=arc + 1e-9).contains(&along)
        } else {
            (arc - 1e-9..=1e-9).contains(&along)
        };
        let excess = (to_p.max(to_m) - span).max(0.0);
        worst = worst.max(excess);
        if excess > 1e-9 || !on_arc {
            return Check::fail(
                NAME,
                format!(
                    "case {i}: prediction {p:?}, match {:?} → {:?}: outside what the two \
                     support ({excess:.3} m beyond, heading {})",
                    m.pose,
                    r.pose,
                    if on_arc { "between" } else { "outside" }
                ),
            );
        }
    }
    Check::pass(
        NAME,
        format!(
            "{} cases: every fused pose within the span of prediction and match, heading on the \
             arc between them; qualities in [0, 1]",
            cases().len()
        ),
    )
}

fn deterministic(plugins: &dyn Plugins, name: &str, f: &dyn Fusion) -> Check {
    const NAME: &str = "same input, same answer";
    let again = match fusion(plugins, name) {
        Ok(f) => f,
        Err(e) => return Check::fail(NAME, e),
    };
    let answers = |f: &dyn Fusion| -> Vec<Option<([u64; 3], u32)>> {
        cases()
            .iter()
            .map(|(p, m)| {
                fuse(f, p, Some(m))
                    .ok()
                    .map(|r| (pose_bits(&r.pose), r.quality.to_bits()))
            })
            .collect()
    };
    let (a, b, c) = (answers(f), answers(&*again), answers(f));
    Check::expect(
        NAME,
        a == b && b == c && a.iter().all(Option::is_some),
        if a == b && b == c {
            "every case fused three times (same instance twice, a new one with the same seed) \
             agrees bit for bit"
        } else {
            "repeated fusions of the same prediction and match differ"
        },
    )
}

fn degenerate_input(f: &dyn Fusion) -> Check {
    const NAME: &str = "survives degenerate input";
    let p = Pose2::new(1.0, -2.0, 0.3);
    let nan = Pose2::new(f64::NAN, -2.0, 0.3);
    let cases: [(&str, Pose2, Option<MatchResult>); 3] = [
        ("a NaN prediction", nan, Some(matched(p, 0.5, 0.4))),
        ("a NaN match", p, Some(matched(nan, 0.5, 0.4))),
        ("a NaN score", p, Some(matched(p, f64::NAN, f64::NAN))),
    ];
    let mut notes = Vec::new();
    for (what, pred, m) in cases {
        match no_panic(|| f.fuse(&pred, m.as_ref())) {
            Err(e) => return Check::fail(NAME, format!("{what}: {e}")),
            Ok(Err(e)) => notes.push(format!("{what}: error ({e})")),
            Ok(Ok(r)) if what == "a NaN score" && !r.pose.is_finite() => {
                return Check::fail(
                    NAME,
                    format!("{what}: a non-finite pose from finite poses, without an error"),
                );
            }
            Ok(Ok(_)) => notes.push(format!("{what}: ok")),
        }
    }
    Check::pass(NAME, notes.join("; "))
}
