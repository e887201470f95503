//! Input quirks detected from the log itself.
//!
//! A pipeline must run "as is" on any log (Filatov et al.'s rule), so what used to be a per-log
//! flag is looked for in every log read: each quirk has a mode `auto` (the default: applied
//! when the log shows it), `on` or `off`, and every read records a [`Detection`] saying what
//! was found, the evidence, whether the correction was applied, and the flag that overrides it.
//!
//! * **Acquisition order** (the reader, [`crate::log`]): scans stamped later than the scan
//!   recorded after them carry delivery times, not acquisition times (Intel's IPC stamps).
//! * **Odometry direction** ([`twist_detection`]): odometry whose pose moves forward while its
//!   own reported speed says the robot reverses integrates an unsigned speed (FR079).
//! * **Beam angles** ([`beam_angle_detection`]): 180 (360) beams declared π/(n − 1) apart over
//!   exactly ±90° are the spread a converter writes for a CARMEN `FLASER` line, which carries
//!   no angles; CARMEN's front laser records them 1° (0.5°) apart from −90°.
//! * **Scan delay** ([`scan_delay_detection`]): laser stamps that are late against the
//!   odometry, estimated by aligning the turns the scans see with the odometry's turns
//!   ([`crate::scan_delay`]).

use std::f64::consts::{FRAC_PI_2, PI};
use std::fmt;
use std::str::FromStr;

use crate::{LaserScan, Log};

/// Whether an input correction is applied: when the log shows the quirk (`Auto`), or always
/// (`On`) or never (`Off`) because the user says so.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Detect {
    #[default]
    Auto,
    On,
    Off,
}

impl Detect {
    pub fn as_str(self) -> &'static str {
        match self {
            Detect::Auto => "auto",
            Detect::On => "on",
            Detect::Off => "off",
        }
    }
}

impl fmt::Display for Detect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Detect {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Detect::Auto),
            "on" | "true" => Ok(Detect::On),
            "off" | "false" => Ok(Detect::Off),
            _ => Err(format!("`{s}`: expected auto, on or off")),
        }
    }
}

/// Where the beams of a scan point: as the log declares, as CARMEN's front laser records
/// them, or decided from the log (`Auto`, the default; [`beam_angle_detection`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum BeamAngles {
    #[default]
    Auto,
    Declared,
    Carmen,
}

impl BeamAngles {
    pub fn as_str(self) -> &'static str {
        match self {
            BeamAngles::Auto => "auto",
            BeamAngles::Declared => "declared",
            BeamAngles::Carmen => "carmen",
        }
    }
}

impl fmt::Display for BeamAngles {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for BeamAngles {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(BeamAngles::Auto),
            "declared" => Ok(BeamAngles::Declared),
            "carmen" => Ok(BeamAngles::Carmen),
            _ => Err(format!("`{s}`: expected auto, declared or carmen")),
        }
    }
}

/// One input quirk looked for: what was found and what was done.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// Which quirk, e.g. `acquisition_order`.
    pub quirk: String,
    /// The mode asked for (`auto` unless a flag said otherwise).
    pub mode: Detect,
    /// Whether the correction was applied to this read.
    pub applied: bool,
    /// What in the log decided it: counts, estimates.
    pub evidence: String,
    /// The command-line option that overrides the detection.
    pub flag: String,
}

impl Detection {
    /// One line for the user: `acquisition_order (auto): applied — evidence; override with …`.
    pub fn note(&self) -> String {
        format!(
            "{} ({}): {} — {}; override with {}",
            self.quirk,
            self.mode,
            if self.applied {
                "applied"
            } else {
                "not applied"
            },
            self.evidence,
            self.flag
        )
    }
}

/// An odometry increment counts as driven backwards when both its samples report a speed
/// below zero (the criterion [`Log::direction_from_twist`] repairs).
fn reversing_increments(log: &Log) -> (usize, usize) {
    let mut reversing = 0;
    let mut forward = 0;
    for w in log.odometry.windows(2) {
        if matches!((w[0].speed, w[1].speed), (Some(a), Some(b)) if a < 0.0 && b < 0.0) {
            reversing += 1;
            if w[0].pose.between(&w[1].pose).x > 0.0 {
                forward += 1;
            }
        }
    }
    (reversing, forward)
}

/// Reversing increments needed before the odometry's direction is judged at all: a handful
/// can be noise around a standstill.
const MIN_REVERSING: usize = 10;

/// Whether the odometry loses the direction of travel: most increments whose reported speed
/// is negative move the pose forward. FR079: 308 of the 320 increments below −0.05 m/s; an
/// odometry that reverses correctly moves backward in all of them, and one without speeds (or
/// one that never reverses) gives no evidence either way.
pub fn twist_detection(log: &Log, mode: Detect) -> Detection {
    let with_speed = log.odometry.iter().filter(|o| o.speed.is_some()).count();
    let (reversing, forward) = reversing_increments(log);
    let shows = reversing >= MIN_REVERSING && 2 * forward > reversing;
    let evidence = if with_speed == 0 {
        "the odometry reports no speed".to_owned()
    } else if reversing == 0 {
        "the odometry never reports a negative speed".to_owned()
    } else {
        format!(
            "{forward} of the {reversing} odometry increments whose reported speed is negative move the pose forward{}",
            if shows {
                ": the pose integrates an unsigned speed"
            } else {
                ""
            }
        )
    };
    Detection {
        quirk: "odometry_direction_from_twist".into(),
        mode,
        applied: match mode {
            Detect::Auto => shows,
            Detect::On => true,
            Detect::Off => false,
        },
        evidence,
        flag: "--odometry-direction-from-twist=auto|on|off".into(),
    }
}

/// Whether a scan declares the spread of a converter that had no angles: n ∈ {180, 360} beams
/// from −π/2, π/(n − 1) apart, up to the precision angles are stored in (f32 in ROS messages,
/// six decimals in CARMEN text, 6e-5 of a 360-beam step): 1e-4 relative, where the two
/// conventions differ by 0.28 % (360 beams) or 0.56 % (180).
fn converter_spread(s: &LaserScan) -> bool {
    let n = s.ranges.len();
    if n != 180 && n != 360 {
        return false;
    }
    let step = PI / (n - 1) as f64;
    (s.angle_min + FRAC_PI_2).abs() < 1e-5 && (s.angle_increment - step).abs() < 1e-4 * step
}

/// Whether the beam angles are CARMEN's. A 180-beam (360-beam) scan declared π/(n − 1) apart
/// over exactly ±90° has the geometry a converter gives a CARMEN `FLASER` line, which records
/// no angles (the benchmark bags' converter, and this crate's CARMEN reader, spread them so);
/// no laser scanner's mode has it (SICK LMS fans are 1°, 0.5° or 0.25° apart, 181 or 361 beams
/// over 180°). CARMEN's front laser records such scans 1° (0.5°) apart from −90°, and
/// openslam_gmapping's CARMEN reader reads them so. Every 180- and 360-beam scan of the log
/// must have that geometry; any other geometry is read as declared.
pub fn beam_angle_detection(log: &Log, mode: BeamAngles) -> Detection {
    let fan: Vec<&LaserScan> = log
        .scans
        .iter()
        .filter(|s| matches!(s.ranges.len(), 180 | 360))
        .collect();
    let spread = fan.iter().filter(|s| converter_spread(s)).count();
    let shows = !fan.is_empty() && spread == fan.len();
    let evidence = if fan.is_empty() {
        "no scan has 180 or 360 beams, where the two conventions differ".to_owned()
    } else if shows {
        format!(
            "all {spread} scans of {} beams are declared π/(n − 1) apart over exactly ±90°, a converter's spread of CARMEN laser lines (which carry no angles): placed 1° (0.5° for 360 beams) apart from −90° as CARMEN records them",
            fan[0].ranges.len()
        )
    } else {
        format!(
            "{spread} of {} scans of 180 or 360 beams are declared π/(n − 1) apart over ±90°: the declared angles are kept",
            fan.len()
        )
    };
    Detection {
        quirk: "beam_angles".into(),
        mode: match mode {
            BeamAngles::Auto => Detect::Auto,
            BeamAngles::Carmen => Detect::On,
            BeamAngles::Declared => Detect::Off,
        },
        applied: match mode {
            BeamAngles::Auto => shows,
            BeamAngles::Carmen => true,
            BeamAngles::Declared => false,
        },
        evidence,
        flag: "--beam-angles=auto|declared|carmen".into(),
    }
}

/// Smallest estimated delay that is applied, seconds: below it the odometry read at the stamp
/// differs from the odometry read at the estimate by less than a scan matcher resolves
/// (0.01 s of a 1 rad/s turn is 0.6°).
pub const MIN_SCAN_DELAY: f64 = 0.01;

/// The laser-to-odometry stamp delay: `Some(d)` as given (0 for none), or `None` to estimate it
/// ([`crate::scan_delay::estimate_scan_delay`]) and apply the estimate when it is at least
/// [`MIN_SCAN_DELAY`] and twice its standard error. Returns the detection and the delay to
/// apply (0 when not applied).
pub fn scan_delay_detection(log: &Log, given: Option<f64>) -> (Detection, f64) {
    let flag = "--scan-delay=auto|SECONDS".to_owned();
    if let Some(d) = given {
        let detection = Detection {
            quirk: "scan_delay".into(),
            mode: if d == 0.0 { Detect::Off } else { Detect::On },
            applied: d != 0.0,
            evidence: format!("{d} s as given"),
            flag,
        };
        return (detection, d);
    }
    let opts = crate::scan_delay::DelayOptions::default();
    let (applied, evidence, seconds) = match crate::scan_delay::estimate_scan_delay(log, &opts) {
        Ok(e) => {
            let significant =
                e.seconds.abs() >= MIN_SCAN_DELAY && e.seconds.abs() > 2.0 * e.std_error;
            let verdict = if significant {
                "the laser stamps are late against the odometry by the estimate".to_owned()
            } else {
                format!("below {MIN_SCAN_DELAY} s or twice its standard error: not applied")
            };
            (significant, format!("estimated {e}; {verdict}"), e.seconds)
        }
        Err(why) => (false, why.to_string(), 0.0),
    };
    let detection = Detection {
        quirk: "scan_delay".into(),
        mode: Detect::Auto,
        applied,
        evidence,
        flag,
    };
    (detection, if applied { seconds } else { 0.0 })
}

/// The scan-delay detection when the log gives nothing to estimate it from (`why`).
pub fn scan_delay_not_estimated(why: &str) -> Detection {
    Detection {
        quirk: "scan_delay".into(),
        mode: Detect::Auto,
        applied: false,
        evidence: format!("not estimated: {why}"),
        flag: "--scan-delay=auto|SECONDS".to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Odometry;
    use slam_core::Pose2;

    fn odometry(reversing_forward: usize, reversing_backward: usize) -> Log {
        let mut odometry = vec![Odometry {
            stamp: 0.0,
            pose: Pose2::IDENTITY,
            speed: Some(-0.3),
        }];
        let mut x = 0.0;
        for k in 0..reversing_forward + reversing_backward {
            x += if k < reversing_forward { 0.03 } else { -0.03 };
            odometry.push(Odometry {
                stamp: (k + 1) as f64 * 0.1,
                pose: Pose2::new(x, 0.0, 0.0),
                speed: Some(-0.3),
            });
        }
        Log {
            odometry,
            ..Default::default()
        }
    }

    #[test]
    fn twist_is_detected_when_reversing_moves_the_pose_forward() {
        let d = twist_detection(&odometry(30, 2), Detect::Auto);
        assert!(d.applied, "{d:?}");
        assert!(d.evidence.starts_with("30 of the 32"), "{}", d.evidence);
        // Odometry that reverses correctly, or reverses too little to judge: not applied.
        assert!(!twist_detection(&odometry(2, 30), Detect::Auto).applied);
        assert!(!twist_detection(&odometry(8, 0), Detect::Auto).applied);
        // The mode overrides the evidence both ways.
        assert!(twist_detection(&odometry(2, 30), Detect::On).applied);
        assert!(!twist_detection(&odometry(30, 2), Detect::Off).applied);
        let none = Log::default();
        assert_eq!(
            twist_detection(&none, Detect::Auto).evidence,
            "the odometry reports no speed"
        );
    }

    fn scan(n: usize, angle_min: f64, increment: f64) -> LaserScan {
        LaserScan {
            stamp: 0.0,
            acquired: 0.0,
            angle_min,
            angle_increment: increment,
            range_min: 0.0,
            range_max: 80.0,
            ranges: vec![1.0; n],
        }
    }

    #[test]
    fn beam_angles_are_carmen_only_for_a_converters_spread() {
        let log = |scans: Vec<LaserScan>| Log {
            scans,
            ..Default::default()
        };
        // The bags' geometry, stored as f32 as ROS does.
        let f32ed = |x: f64| x as f32 as f64;
        let spread = log(vec![scan(180, f32ed(-FRAC_PI_2), f32ed(PI / 179.0)); 3]);
        assert!(beam_angle_detection(&spread, BeamAngles::Auto).applied);
        // A real 1° fan, a 0.5° fan over 100°, or one odd scan among spread ones: declared.
        let real = log(vec![scan(180, -FRAC_PI_2, PI / 180.0)]);
        assert!(!beam_angle_detection(&real, BeamAngles::Auto).applied);
        let mut mixed = spread.scans.clone();
        mixed.push(scan(180, -1.0, PI / 179.0));
        assert!(!beam_angle_detection(&log(mixed), BeamAngles::Auto).applied);
        // 181 beams are the same under both conventions: nothing to decide.
        let d = beam_angle_detection(
            &log(vec![scan(181, -FRAC_PI_2, PI / 180.0)]),
            BeamAngles::Auto,
        );
        assert!(!d.applied && d.evidence.starts_with("no scan has 180 or 360"));
        assert!(beam_angle_detection(&real, BeamAngles::Carmen).applied);
        assert!(!beam_angle_detection(&spread, BeamAngles::Declared).applied);
    }

    #[test]
    fn modes_parse_and_print() {
        for m in [Detect::Auto, Detect::On, Detect::Off] {
            assert_eq!(m.as_str().parse::<Detect>(), Ok(m));
        }
        assert_eq!("true".parse::<Detect>(), Ok(Detect::On));
        assert!(
            "yes"
                .parse::<Detect>()
                .unwrap_err()
                .contains("auto, on or off")
        );
        for m in [BeamAngles::Auto, BeamAngles::Declared, BeamAngles::Carmen] {
            assert_eq!(m.as_str().parse::<BeamAngles>(), Ok(m));
        }
    }
}
