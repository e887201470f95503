//! Fault files: `[[fault]]` tables read strictly, with `file:line:column` errors.

use std::ops::Range;
use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

use crate::FaultError;

/// When a fault strikes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum At {
    /// Seconds after the log's first scan (its acquisition time).
    Seconds(f64),
    /// At the start of the `count` fastest turns of the odometry ([`crate::fastest_turns`]).
    Turns,
}

/// What a fault does; the parameters of each kind, defaults filled in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FaultKind {
    /// Odometry samples inside a window repeat the last pose before it; the first sample
    /// after is the true one, so one increment carries the whole hidden motion.
    OdometryStall,
    /// Odometry samples inside a window are removed.
    OdometryDropout,
    /// From each window start on, the odometry is moved rigidly: the robot's position jumps
    /// by (`dx`, `dy`) in the odometry frame and its heading by `dtheta`, the path after
    /// turning about the position of the jump, so every later increment is as recorded.
    OdometryJump { dx: f64, dy: f64, dtheta: f64 },
    /// Increments ending inside a window are re-integrated with a heading drift (rad/s) and
    /// scale errors: translation × (1 + `translation_scale`), rotation × (1 +
    /// `rotation_scale`). The first pose is kept.
    OdometryBias {
        heading_drift: f64,
        translation_scale: f64,
        rotation_scale: f64,
    },
    /// Keep every `keep_every`-th scan inside a window (the first one kept).
    ScanDecimation { keep_every: usize },
    /// Drop each scan inside a window with probability `probability`.
    DroppedScans { probability: f64 },
    /// Each beam of a scan inside a window independently reads no return (`range_max + 1`)
    /// with probability `probability`.
    MaxRangeBeams { probability: f64 },
    /// Each beam of a scan inside a window independently reads a uniform range in
    /// [`min_range`, `max_range`) metres with probability `probability`.
    SpuriousShortBeams {
        probability: f64,
        min_range: f64,
        max_range: f64,
    },
    /// Every scan was taken `delay` seconds before its stamp: odometry stamps move `delay`
    /// earlier (scan stamps, which name the poses in outputs, stay).
    ScanDelay { delay: f64 },
}

impl FaultKind {
    /// The `kind` string of the fault file.
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::OdometryStall => "odometry_stall",
            FaultKind::OdometryDropout => "odometry_dropout",
            FaultKind::OdometryJump { .. } => "odometry_jump",
            FaultKind::OdometryBias { .. } => "odometry_bias",
            FaultKind::ScanDecimation { .. } => "scan_decimation",
            FaultKind::DroppedScans { .. } => "dropped_scans",
            FaultKind::MaxRangeBeams { .. } => "max_range_beams",
            FaultKind::SpuriousShortBeams { .. } => "spurious_short_beams",
            FaultKind::ScanDelay { .. } => "scan_delay",
        }
    }
}

/// Every `kind` a fault file may name.
pub const KINDS: [&str; 9] = [
    "odometry_stall",
    "odometry_dropout",
    "odometry_jump",
    "odometry_bias",
    "scan_decimation",
    "dropped_scans",
    "max_range_beams",
    "spurious_short_beams",
    "scan_delay",
];

/// One `[[fault]]` table: what it does and the windows it acts in.
///
/// A fault acts in `count` windows `[t, t + duration]`: the first at `at`, the next
/// `every` seconds apart (or at the next fastest turns with `at = "turns"`). Without a
/// duration a window lasts to the end of the log.
#[derive(Clone, Debug, PartialEq)]
pub struct Fault {
    pub kind: FaultKind,
    pub at: At,
    pub count: usize,
    pub every: Option<f64>,
    pub duration: Option<f64>,
}

impl Fault {
    /// A canonical one-line text of everything that defines the fault (defaults filled in),
    /// so that two files meaning the same thing give the same text.
    pub fn canonical(&self) -> String {
        let at = match self.at {
            At::Seconds(s) => format!("{s}"),
            At::Turns => "turns".into(),
        };
        let opt = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_else(|| "-".into());
        let params = match self.kind {
            FaultKind::OdometryStall | FaultKind::OdometryDropout => String::new(),
            FaultKind::OdometryJump { dx, dy, dtheta } => {
                format!(" dx={dx} dy={dy} dtheta={dtheta}")
            }
            FaultKind::OdometryBias {
                heading_drift,
                translation_scale,
                rotation_scale,
            } => format!(
                " heading_drift={heading_drift} translation_scale={translation_scale} rotation_scale={rotation_scale}"
            ),
            FaultKind::ScanDecimation { keep_every } => format!(" keep_every={keep_every}"),
            FaultKind::DroppedScans { probability } | FaultKind::MaxRangeBeams { probability } => {
                format!(" probability={probability}")
            }
            FaultKind::SpuriousShortBeams {
                probability,
                min_range,
                max_range,
            } => format!(" probability={probability} min_range={min_range} max_range={max_range}"),
            FaultKind::ScanDelay { delay } => format!(" delay={delay}"),
        };
        format!(
            "{} at={at} count={} every={} duration={}{params}",
            self.kind.name(),
            self.count,
            opt(self.every),
            opt(self.duration)
        )
    }
}

/// A validated fault file: its faults, applied in file order.
#[derive(Clone, Debug, PartialEq)]
pub struct FaultSpec {
    /// Where it was read from (names it in notes and errors).
    pub origin: String,
    pub faults: Vec<Fault>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpec {
    #[serde(default)]
    fault: Vec<Spanned<RawFault>>,
}

/// Every key any kind takes; which apply to a kind is checked after parsing, so that a key
/// of the wrong kind is reported at its own line.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFault {
    kind: Spanned<String>,
    at: Option<Spanned<toml::Value>>,
    count: Option<Spanned<i64>>,
    every: Option<Spanned<f64>>,
    duration: Option<Spanned<f64>>,
    dx: Option<Spanned<f64>>,
    dy: Option<Spanned<f64>>,
    dtheta: Option<Spanned<f64>>,
    heading_drift: Option<Spanned<f64>>,
    translation_scale: Option<Spanned<f64>>,
    rotation_scale: Option<Spanned<f64>>,
    keep_every: Option<Spanned<i64>>,
    probability: Option<Spanned<f64>>,
    min_range: Option<Spanned<f64>>,
    max_range: Option<Spanned<f64>>,
    delay: Option<Spanned<f64>>,
}

impl RawFault {
    /// The keys present besides `kind`, with their spans.
    fn present(&self) -> Vec<(&'static str, Range<usize>)> {
        fn s<T>(
            name: &'static str,
            v: &Option<Spanned<T>>,
        ) -> Option<(&'static str, Range<usize>)> {
            v.as_ref().map(|v| (name, v.span()))
        }
        [
            s("at", &self.at),
            s("count", &self.count),
            s("every", &self.every),
            s("duration", &self.duration),
            s("dx", &self.dx),
            s("dy", &self.dy),
            s("dtheta", &self.dtheta),
            s("heading_drift", &self.heading_drift),
            s("translation_scale", &self.translation_scale),
            s("rotation_scale", &self.rotation_scale),
            s("keep_every", &self.keep_every),
            s("probability", &self.probability),
            s("min_range", &self.min_range),
            s("max_range", &self.max_range),
            s("delay", &self.delay),
        ]
        .into_iter()
        .flatten()
        .collect()
    }
}

/// The keys a kind takes besides `kind`.
fn keys_of(kind: &str) -> &'static [&'static str] {
    const WINDOW: [&str; 4] = ["at", "count", "every", "duration"];
    match kind {
        "odometry_stall" | "odometry_dropout" => &WINDOW,
        "odometry_jump" => &["at", "count", "every", "dx", "dy", "dtheta"],
        "odometry_bias" => &[
            "at",
            "count",
            "every",
            "duration",
            "heading_drift",
            "translation_scale",
            "rotation_scale",
        ],
        "scan_decimation" => &["at", "count", "every", "duration", "keep_every"],
        "dropped_scans" | "max_range_beams" => &["at", "count", "every", "duration", "probability"],
        "spurious_short_beams" => &[
            "at",
            "count",
            "every",
            "duration",
            "probability",
            "min_range",
            "max_range",
        ],
        "scan_delay" => &["delay"],
        _ => &[],
    }
}

/// Byte offset → 1-based line and column (in characters).
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

struct Located<'a> {
    origin: &'a str,
    text: &'a str,
}

impl Located<'_> {
    fn err(&self, span: Range<usize>, message: impl Into<String>) -> FaultError {
        let (line, column) = line_col(self.text, span.start);
        FaultError::Spec {
            file: self.origin.to_owned(),
            line,
            column,
            message: message.into().trim().replace('\n', " "),
        }
    }

    fn float(
        &self,
        v: &Option<Spanned<f64>>,
        key: &str,
        default: f64,
        ok: impl Fn(f64) -> bool,
        expected: &str,
    ) -> Result<f64, FaultError> {
        match v {
            None => Ok(default),
            Some(s) if s.get_ref().is_finite() && ok(*s.get_ref()) => Ok(*s.get_ref()),
            Some(s) => Err(self.err(
                s.span(),
                format!("`{key}` must be {expected}, not {}", s.get_ref()),
            )),
        }
    }

    fn probability(&self, v: &Option<Spanned<f64>>, default: f64) -> Result<f64, FaultError> {
        self.float(
            v,
            "probability",
            default,
            |p| (0.0..=1.0).contains(&p),
            "in [0, 1]",
        )
    }
}

fn any(_: f64) -> bool {
    true
}

impl FaultSpec {
    /// Parses a fault file's text; `origin` names it in errors (e.g. the path). Errors are
    /// one line, `origin:line:column: message`, pointing at the offending key.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<FaultSpec, FaultError> {
        let loc = Located { origin, text };
        let raw: RawSpec =
            toml::from_str(text).map_err(|e| loc.err(e.span().unwrap_or(0..0), e.message()))?;
        if raw.fault.is_empty() {
            return Err(loc.err(
                0..0,
                "no faults: add at least one [[fault]] table with `kind = \"...\"`",
            ));
        }
        let faults = raw
            .fault
            .iter()
            .map(|f| parse_fault(&loc, f.get_ref()))
            .collect::<Result<_, _>>()?;
        Ok(FaultSpec {
            origin: origin.to_owned(),
            faults,
        })
    }

    /// Reads a fault file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<FaultSpec, FaultError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| FaultError::Io {
            file: name.clone(),
            source,
        })?;
        FaultSpec::from_toml_str(&text, &name)
    }

    /// What the file defines, one fault a line, defaults filled in: the same for every
    /// spelling of the same faults (comments, key order, defaults written out or not).
    pub fn canonical(&self) -> String {
        self.faults.iter().map(|f| f.canonical() + "\n").collect()
    }
}

fn parse_fault(loc: &Located<'_>, r: &RawFault) -> Result<Fault, FaultError> {
    let kind = r.kind.get_ref().as_str();
    if !KINDS.contains(&kind) {
        return Err(loc.err(
            r.kind.span(),
            format!(
                "unknown fault kind `{kind}`; expected one of {}",
                KINDS.join(", ")
            ),
        ));
    }
    let allowed = keys_of(kind);
    for (key, span) in r.present() {
        if !allowed.contains(&key) {
            return Err(loc.err(
                span,
                format!(
                    "`{key}` does not apply to {kind} (it takes {})",
                    allowed.join(", ")
                ),
            ));
        }
    }
    let positive = |p: f64| p > 0.0;
    let kind = match kind {
        "odometry_stall" => FaultKind::OdometryStall,
        "odometry_dropout" => FaultKind::OdometryDropout,
        "odometry_jump" => FaultKind::OdometryJump {
            dx: loc.float(&r.dx, "dx", 0.2, any, "finite")?,
            dy: loc.float(&r.dy, "dy", 0.0, any, "finite")?,
            dtheta: loc.float(&r.dtheta, "dtheta", 0.1, any, "finite")?,
        },
        "odometry_bias" => FaultKind::OdometryBias {
            heading_drift: loc.float(&r.heading_drift, "heading_drift", 0.01, any, "finite")?,
            translation_scale: loc.float(
                &r.translation_scale,
                "translation_scale",
                0.05,
                |s| s > -1.0,
                "above -1",
            )?,
            rotation_scale: loc.float(
                &r.rotation_scale,
                "rotation_scale",
                0.05,
                |s| s > -1.0,
                "above -1",
            )?,
        },
        "scan_decimation" => FaultKind::ScanDecimation {
            keep_every: match &r.keep_every {
                None => 4,
                Some(k) if *k.get_ref() >= 2 => *k.get_ref() as usize,
                Some(k) => {
                    return Err(loc.err(
                        k.span(),
                        format!("`keep_every` must be at least 2, not {}", k.get_ref()),
                    ));
                }
            },
        },
        "dropped_scans" => FaultKind::DroppedScans {
            probability: loc.probability(&r.probability, 0.2)?,
        },
        "max_range_beams" => FaultKind::MaxRangeBeams {
            probability: loc.probability(&r.probability, 0.2)?,
        },
        "spurious_short_beams" => {
            let min_range = loc.float(&r.min_range, "min_range", 0.05, |m| m >= 0.0, "≥ 0")?;
            let max_range = loc.float(
                &r.max_range,
                "max_range",
                0.5,
                |m| m > min_range,
                &format!("above min_range ({min_range})"),
            )?;
            FaultKind::SpuriousShortBeams {
                probability: loc.probability(&r.probability, 0.05)?,
                min_range,
                max_range,
            }
        }
        "scan_delay" => FaultKind::ScanDelay {
            delay: loc.float(&r.delay, "delay", 0.1, any, "a finite number of seconds")?,
        },
        _ => unreachable!("checked against KINDS"),
    };
    // Stalls and dropouts are short by nature and default to the turns they hide.
    let windowed = matches!(kind, FaultKind::OdometryStall | FaultKind::OdometryDropout);
    let at = match &r.at {
        None if windowed => At::Turns,
        None if matches!(kind, FaultKind::OdometryJump { .. }) => At::Seconds(10.0),
        None => At::Seconds(0.0),
        Some(v) => match v.get_ref() {
            toml::Value::String(s) if s == "turns" => At::Turns,
            toml::Value::Integer(i) if *i >= 0 => At::Seconds(*i as f64),
            toml::Value::Float(x) if x.is_finite() && *x >= 0.0 => At::Seconds(*x),
            other => {
                return Err(loc.err(
                    v.span(),
                    format!(
                        "`at` must be seconds after the first scan (≥ 0) or \"turns\", not {other}"
                    ),
                ));
            }
        },
    };
    let count = match &r.count {
        None if at == At::Turns => 3,
        None => 1,
        Some(c) if *c.get_ref() >= 1 => *c.get_ref() as usize,
        Some(c) => {
            return Err(loc.err(
                c.span(),
                format!("`count` must be at least 1, not {}", c.get_ref()),
            ));
        }
    };
    let duration = match &r.duration {
        None if matches!(kind, FaultKind::OdometryStall) => Some(0.8),
        None if matches!(kind, FaultKind::OdometryDropout) => Some(2.0),
        None => None,
        Some(d) if d.get_ref().is_finite() && *d.get_ref() > 0.0 => Some(*d.get_ref()),
        Some(d) => {
            return Err(loc.err(
                d.span(),
                format!("`duration` must be positive seconds, not {}", d.get_ref()),
            ));
        }
    };
    let every = match &r.every {
        None => None,
        Some(e) if at == At::Turns => {
            return Err(loc.err(
                e.span(),
                "`every` does not apply with at = \"turns\" (turns are at least duration + 5 s apart)",
            ));
        }
        Some(e) if !(e.get_ref().is_finite() && positive(*e.get_ref())) => {
            return Err(loc.err(
                e.span(),
                format!("`every` must be positive seconds, not {}", e.get_ref()),
            ));
        }
        Some(e) if duration.is_some_and(|d| *e.get_ref() <= d) => {
            return Err(loc.err(
                e.span(),
                "`every` must be longer than `duration` (windows must not overlap)",
            ));
        }
        Some(e) => Some(*e.get_ref()),
    };
    if count > 1 {
        let span = r.count.as_ref().map_or(0..0, |c| c.span());
        if every.is_none() && at != At::Turns {
            return Err(loc.err(
                span,
                "`count` above 1 with a time `at` needs `every` (seconds between repeats)",
            ));
        }
        // A jump is an instant; any other fault without a duration lasts to the end of the
        // log, so its repeats would overlap.
        if duration.is_none() && !matches!(kind, FaultKind::OdometryJump { .. }) {
            return Err(loc.err(
                span,
                "`count` above 1 needs `duration` (without one a window lasts to the end of the log)",
            ));
        }
    }
    Ok(Fault {
        kind,
        at,
        count,
        every,
        duration,
    })
}
