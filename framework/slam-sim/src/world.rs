//! Floor plans: walls as line segments, the built-in worlds, user world files (TOML) and a
//! ground-truth occupancy raster.
//!
//! A world file looks like
//!
//! ```toml
//! [[wall]]
//! from = [0.0, 0.0]
//! to = [10.0, 0.0]
//!
//! [[waypoint]]          # optional: the default robot path through this world
//! at = [1.0, 1.0]
//! ```
//!
//! Parsing is strict (unknown keys are errors) so that a typo never silently changes a world.

use std::path::Path;

use serde::{Deserialize, Serialize};
use slam_core::grid::Raster;

use crate::error::{SimError, parse_error};
use crate::geom;

/// One wall: the closed segment `from`–`to`, in metres in the world frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    pub from: [f64; 2],
    pub to: [f64; 2],
}

impl Segment {
    pub const fn new(from: [f64; 2], to: [f64; 2]) -> Self {
        Segment { from, to }
    }

    pub fn length(&self) -> f64 {
        geom::hypot(self.to[0] - self.from[0], self.to[1] - self.from[1])
    }
}

/// A floor plan and the robot path that goes with it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct World {
    pub walls: Vec<Segment>,
    /// Default robot path (waypoints in metres) for this world; empty if the world has none,
    /// in which case the simulator config must give one.
    pub path: Vec<[f64; 2]>,
}

/// Axis-aligned bounds `(min_x, min_y, max_x, max_y)`.
pub type Bounds = (f64, f64, f64, f64);

const BUILTIN_NAMES: [&str; 3] = ["office", "corridor", "loop"];

impl World {
    /// Names accepted by [`World::builtin`]; the first is the default.
    pub fn names() -> &'static [&'static str] {
        &BUILTIN_NAMES
    }

    /// A built-in world by name (`"office"`, `"corridor"`, `"loop"`).
    pub fn builtin(name: &str) -> Option<World> {
        match name {
            "office" => Some(office()),
            "corridor" => Some(corridor()),
            "loop" => Some(loop_world()),
            _ => None,
        }
    }

    /// Parses a world file (`[[wall]]` and optional `[[waypoint]]` tables only). `origin` names
    /// the text in error messages, e.g. the file path.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<World, SimError> {
        let file: WorldFile = toml::from_str(text).map_err(|e| parse_error(origin, text, &e))?;
        let world = World {
            walls: file.wall,
            path: file.waypoint,
        };
        world
            .validate()
            .map_err(|m| SimError::Invalid(format!("{origin}: {m}")))?;
        Ok(world)
    }

    /// Reads and parses a world file.
    pub fn from_toml_file(path: impl AsRef<Path>) -> Result<World, SimError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            file: path.display().to_string(),
            source,
        })?;
        World::from_toml_str(&text, &path.display().to_string())
    }

    /// The world as a world file, readable by [`World::from_toml_str`].
    pub fn to_toml_string(&self) -> String {
        let file = WorldFile {
            wall: self.walls.clone(),
            waypoint: self.path.clone(),
        };
        toml::to_string(&file).expect("a world always serialises")
    }

    /// Bounds of all walls, or `None` for a world without walls.
    pub fn bounds(&self) -> Option<Bounds> {
        let mut it = self.walls.iter().flat_map(|s| [s.from, s.to]);
        let first = it.next()?;
        Some(it.fold(
            (first[0], first[1], first[0], first[1]),
            |(x0, y0, x1, y1), p| (x0.min(p[0]), y0.min(p[1]), x1.max(p[0]), y1.max(p[1])),
        ))
    }

    /// Length of the default path in metres.
    pub fn path_length(&self) -> f64 {
        path_length(&self.path)
    }

    /// Checks that there are walls and that every coordinate is finite.
    pub(crate) fn validate(&self) -> Result<(), String> {
        if self.walls.is_empty() {
            return Err("the world has no walls (add [[wall]] tables)".into());
        }
        for (i, w) in self.walls.iter().enumerate() {
            if !w.from.iter().chain(&w.to).all(|v| v.is_finite()) {
                return Err(format!("wall {} has a non-finite coordinate", i + 1));
            }
        }
        for (i, p) in self.path.iter().enumerate() {
            if !p.iter().all(|v| v.is_finite()) {
                return Err(format!("waypoint {} has a non-finite coordinate", i + 1));
            }
        }
        Ok(())
    }
}

pub(crate) fn path_length(path: &[[f64; 2]]) -> f64 {
    path.windows(2)
        .map(|w| geom::hypot(w[1][0] - w[0][0], w[1][1] - w[0][1]))
        .sum()
}

/// Layout of a world file.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldFile {
    #[serde(default)]
    wall: Vec<Segment>,
    #[serde(
        default,
        with = "waypoint_tables",
        skip_serializing_if = "Vec::is_empty"
    )]
    waypoint: Vec<[f64; 2]>,
}

/// (De)serialises a path as an array of `[[waypoint]] at = [x, y]` tables, so that world files
/// and simulator configs spell waypoints the same way while Rust code uses plain points.
pub(crate) mod waypoint_tables {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Waypoint {
        at: [f64; 2],
    }

    pub fn serialize<S: Serializer>(path: &[[f64; 2]], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(path.iter().map(|&at| Waypoint { at }))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; 2]>, D::Error> {
        Ok(Vec::<Waypoint>::deserialize(d)?
            .into_iter()
            .map(|w| w.at)
            .collect())
    }
}

// ---------------------------------------------------------------------------------------------
// Built-in worlds. Coordinates are metres; every path keeps ≥ 0.9 m from all walls (tested).

/// Collects walls with helpers for the shapes floor plans are made of.
#[derive(Default)]
struct Plan {
    walls: Vec<Segment>,
}

impl Plan {
    fn wall(&mut self, ax: f64, ay: f64, bx: f64, by: f64) {
        self.walls.push(Segment::new([ax, ay], [bx, by]));
    }

    /// A closed axis-aligned box (pillar, cabinet, desk, or an outer boundary).
    fn rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64) {
        self.wall(x0, y0, x1, y0);
        self.wall(x1, y0, x1, y1);
        self.wall(x1, y1, x0, y1);
        self.wall(x0, y1, x0, y0);
    }

    /// A horizontal wall at `y` from `x0` to `x1` with door openings `gaps` (sorted `(a, b)`).
    fn hwall(&mut self, y: f64, x0: f64, x1: f64, gaps: &[(f64, f64)]) {
        let mut x = x0;
        for &(a, b) in gaps {
            self.wall(x, y, a, y);
            x = b;
        }
        self.wall(x, y, x1, y);
    }

    /// A vertical wall at `x` from `y0` to `y1` with door openings `gaps`.
    fn vwall(&mut self, x: f64, y0: f64, y1: f64, gaps: &[(f64, f64)]) {
        let mut y = y0;
        for &(a, b) in gaps {
            self.wall(x, y, x, a);
            y = b;
        }
        self.wall(x, y, x, y1);
    }

    /// A horizontal wall with recessed niches (closed door alcoves) `depth` deep (positive:
    /// towards +y). Niches break the translational symmetry of long corridors.
    fn hwall_niches(&mut self, y: f64, x0: f64, x1: f64, niches: &[(f64, f64)], depth: f64) {
        self.hwall(y, x0, x1, niches);
        for &(a, b) in niches {
            let yd = y + depth;
            self.wall(a, y, a, yd);
            self.wall(a, yd, b, yd);
            self.wall(b, yd, b, y);
        }
    }

    /// A vertical wall with niches `depth` deep (positive: towards +x).
    fn vwall_niches(&mut self, x: f64, y0: f64, y1: f64, niches: &[(f64, f64)], depth: f64) {
        self.vwall(x, y0, y1, niches);
        for &(a, b) in niches {
            let xd = x + depth;
            self.wall(x, a, xd, a);
            self.wall(xd, a, xd, b);
            self.wall(xd, b, x, b);
        }
    }
}

/// 30 m × 20 m office: a 2 m wide corridor ring (outer edge x 6–24, y 4–16) around a central
/// meeting area, with eight rooms between the ring and the outer walls, open doors, pillars and
/// furniture. The path drives once around the ring (52 m) and stops where it started.
fn office() -> World {
    let mut p = Plan::default();
    // Building shell.
    p.rect(0.0, 0.0, 30.0, 20.0);
    // Outer edge of the corridor ring, extended to the shell as room partitions.
    p.vwall(6.0, 0.0, 20.0, &[(6.5, 7.5), (12.5, 13.5)]);
    p.vwall(24.0, 0.0, 20.0, &[(7.0, 8.0), (12.0, 13.0)]);
    p.hwall(4.0, 6.0, 24.0, &[(9.5, 10.5), (15.0, 16.0), (20.0, 21.0)]);
    p.hwall(16.0, 6.0, 24.0, &[(10.0, 11.0), (18.5, 19.5)]);
    // Room partitions: west and east wings split in two, three south rooms, two north rooms.
    p.wall(0.0, 10.0, 6.0, 10.0);
    p.wall(24.0, 10.0, 30.0, 10.0);
    p.wall(12.0, 0.0, 12.0, 4.0);
    p.wall(18.0, 0.0, 18.0, 4.0);
    p.wall(15.0, 16.0, 15.0, 20.0);
    // Inner edge of the ring: the central meeting area with three doors.
    p.hwall(6.0, 8.0, 22.0, &[(11.0, 12.0)]);
    p.hwall(14.0, 8.0, 22.0, &[(16.0, 17.0)]);
    p.vwall(8.0, 6.0, 14.0, &[]);
    p.vwall(22.0, 6.0, 14.0, &[(9.5, 10.5)]);
    // Pillars and a table in the meeting area, seen through its doors.
    p.rect(10.8, 9.8, 11.2, 10.2);
    p.rect(14.8, 9.8, 15.2, 10.2);
    p.rect(18.8, 9.8, 19.2, 10.2);
    p.rect(13.5, 11.5, 16.5, 12.5);
    // Furniture in the rooms.
    p.rect(1.0, 1.0, 2.0, 2.0);
    p.rect(0.2, 12.0, 0.8, 14.0);
    p.rect(13.0, 1.0, 15.0, 1.8);
    p.rect(20.0, 0.5, 22.5, 1.5);
    p.rect(27.0, 15.0, 28.5, 16.0);
    p.rect(27.0, 4.0, 27.5, 4.5);
    p.rect(8.0, 18.0, 10.0, 19.0);
    p.rect(20.0, 18.5, 22.0, 19.5);
    World {
        walls: p.walls,
        path: vec![
            [9.0, 5.0],
            [23.0, 5.0],
            [23.0, 15.0],
            [7.0, 15.0],
            [7.0, 5.0],
            [9.0, 5.0],
        ],
    }
}

/// A 60 m × 2.4 m corridor with four shallow door recesses and closed ends: with a 20 m laser
/// the middle third sees no end wall, so scan matching is unconstrained along the corridor.
fn corridor() -> World {
    let mut p = Plan::default();
    p.hwall_niches(0.0, 0.0, 60.0, &[(12.0, 13.0), (37.0, 38.0)], -0.25);
    p.hwall_niches(2.4, 0.0, 60.0, &[(24.0, 25.0), (49.0, 50.0)], 0.25);
    p.wall(0.0, 0.0, 0.0, 2.4);
    p.wall(60.0, 0.0, 60.0, 2.4);
    World {
        walls: p.walls,
        path: vec![[2.0, 1.2], [58.0, 1.2]],
    }
}

/// A 40 m × 30 m rectangular loop of 2 m wide corridors with irregularly spaced door niches
/// (so no two stretches look alike). The path goes once around (132 m) back to its start.
fn loop_world() -> World {
    let mut p = Plan::default();
    let d = 0.5;
    // Outer walls, niches pointing away from the corridor.
    p.hwall_niches(
        0.0,
        0.0,
        40.0,
        &[(8.0, 9.0), (19.0, 20.5), (31.0, 32.0)],
        -d,
    );
    p.vwall_niches(40.0, 0.0, 30.0, &[(7.0, 8.0), (18.0, 19.5)], d);
    p.hwall_niches(
        30.0,
        0.0,
        40.0,
        &[(10.0, 11.0), (24.0, 25.0), (33.0, 34.5)],
        d,
    );
    p.vwall_niches(0.0, 0.0, 30.0, &[(9.0, 10.0), (20.0, 21.0)], -d);
    // Inner block, niches pointing into it.
    p.hwall_niches(2.0, 2.0, 38.0, &[(14.0, 15.0), (27.0, 28.0)], d);
    p.vwall_niches(38.0, 2.0, 28.0, &[(12.0, 13.0)], -d);
    p.hwall_niches(28.0, 2.0, 38.0, &[(6.0, 7.0), (18.0, 19.5)], -d);
    p.vwall_niches(2.0, 2.0, 28.0, &[(15.0, 16.0)], d);
    World {
        walls: p.walls,
        path: vec![
            [6.0, 1.0],
            [39.0, 1.0],
            [39.0, 29.0],
            [1.0, 29.0],
            [1.0, 1.0],
            [6.0, 1.0],
        ],
    }
}

// ---------------------------------------------------------------------------------------------
// Ground-truth raster.

/// Rasterises the walls at `resolution` metres per cell, with a one-metre free margin around
/// the walls' bounds; the origin is a multiple of the resolution so rasters of different
/// worlds at the same resolution share a grid. A cell is 1.0 where a wall passes through it
/// and 0.0 elsewhere (never NaN: the world is known everywhere); row 0 is the bottom
/// (smallest y) row, as in ROS `nav_msgs/OccupancyGrid`.
pub fn render_world(world: &World, resolution: f64) -> Raster {
    assert!(
        resolution.is_finite() && resolution > 0.0,
        "resolution must be positive"
    );
    let (x0, y0, x1, y1) = world.bounds().unwrap_or((0.0, 0.0, 0.0, 0.0));
    let origin_x = ((x0 - 1.0) / resolution).floor() * resolution;
    let origin_y = ((y0 - 1.0) / resolution).floor() * resolution;
    let width = (((x1 + 1.0 - origin_x) / resolution).ceil() as usize).max(1);
    let height = (((y1 + 1.0 - origin_y) / resolution).ceil() as usize).max(1);
    let mut raster = Raster {
        width,
        height,
        origin_x,
        origin_y,
        resolution,
        cells: vec![0.0; width * height],
    };
    for w in &world.walls {
        // Sampling at an eighth of a cell marks every cell the wall crosses except, at worst,
        // a corner clipped by less than 1/8 cell, which is fine for a ground-truth picture.
        let n = ((w.length() / (resolution / 8.0)).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let x = w.from[0] + (w.to[0] - w.from[0]) * t;
            let y = w.from[1] + (w.to[1] - w.from[1]) * t;
            if let Some((ix, iy)) = raster.cell_of(x, y) {
                raster.cells[iy * width + ix] = 1.0;
            }
        }
    }
    raster
}
