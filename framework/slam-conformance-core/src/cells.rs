//! Checks of a grid cell model: its layout is usable, a scan integrated at its true pose makes
//! the cells along its beams freer and its end points more occupied (by layer 0, occupancy),
//! it writes only the tiles its footprint declared, the same scans give the same cells, a
//! repeated scan confirms rather than undoes its evidence, and degenerate input is survived.

use slam_core::grid::{TILE_SIDE, TileKey, TiledGrid};
use slam_core::stages::{CellLayout, CellModel};
use slam_core::{Pose2, Scan, Stage, StageKind};

use crate::report::{Check, no_panic};
use crate::world::{Drive, office};
use crate::{Plugins, build};

/// Cell models tried, in order, when a check needs one (a scan matcher's map, a map store's
/// drive): the first whose layout has the layers needed. These are the framework's
/// reference models, of tinySLAM/slam-constructor, Cartographer and GMapping.
pub const REFERENCE_CELLS: &[&str] = &["mean_probability", "probability_odds", "hit_mean"];

/// Map resolution of the checks, metres (the default of the framework's map stores).
const RESOLUTION: f64 = 0.05;
/// Scans of the noise-free office drive integrated (each into a fresh grid where it matters).
const SCANS: [usize; 3] = [10, 30, 50];
/// Beams shorter than this are left out of the free-space measurement (their midpoint is
/// too close to the wall for any wall profile to leave it free), metres.
const MIN_BEAM: f32 = 1.0;
/// Fraction of beams whose end cell must read more occupied, and whose midpoint freer, than a
/// never-observed cell. The framework's models reach 0.88–1.0 for end cells (the rest: end
/// cells crossed by a neighbouring beam at a grazing angle, which a hit/visit ratio then
/// reads as 0.5) and 1.0 for midpoints; a model that inverts the evidence reaches 0.
const EVIDENCE_FRACTION: f64 = 0.8;
/// Margin round a scan's end points of the area a footprint check lets a model write, metres.
const MARGIN: f64 = 3.0;

fn cell_model(plugins: &dyn Plugins, name: &str) -> Result<Box<dyn CellModel>, String> {
    match build(plugins, StageKind::CellModel, name, 1)? {
        Stage::CellModel(c) => Ok(c),
        _ => unreachable!("build checks the kind"),
    }
}

pub(crate) fn checks(plugins: &dyn Plugins, name: &str) -> Vec<Check> {
    let cells = match cell_model(plugins, name) {
        Ok(c) => c,
        Err(e) => return vec![Check::fail("builds", e)],
    };
    let (layout_check, layout) = declares_layout(&*cells);
    let Some(layout) = layout else {
        return vec![layout_check];
    };
    let drive = office(SCANS[SCANS.len() - 1] + 1, false, 0);
    vec![
        layout_check,
        marks_free_and_occupied(&*cells, &layout, &drive),
        writes_only_its_footprint(&*cells, &layout, &drive),
        deterministic(plugins, name, &*cells, &layout, &drive),
        repeats_confirm(&*cells, &layout, &drive),
        degenerate_input(&*cells, &layout, &drive),
    ]
}

fn declares_layout(cells: &dyn CellModel) -> (Check, Option<CellLayout>) {
    const NAME: &str = "declares a usable layout";
    let l = match no_panic(|| cells.layout()) {
        Ok(l) => l,
        Err(p) => return (Check::fail(NAME, p), None),
    };
    let problem = if l.names.first().map(String::as_str) != Some("occupancy") {
        Some(format!("layer 0 is {:?}, not `occupancy`", l.names.first()))
    } else if l.defaults.len() != l.names.len() {
        Some(format!(
            "{} layer names but {} defaults",
            l.names.len(),
            l.defaults.len()
        ))
    } else if !(0.0..=1.0).contains(&l.defaults[0]) {
        Some(format!(
            "the default occupancy {} is not a probability",
            l.defaults[0]
        ))
    } else if l.defaults.iter().any(|d| !d.is_finite()) {
        Some(format!("a default is not finite: {:?}", l.defaults))
    } else if (1..l.names.len()).any(|i| l.names[..i].contains(&l.names[i])) {
        Some(format!("a layer name repeats: {:?}", l.names))
    } else {
        None
    };
    match problem {
        Some(p) => (Check::fail(NAME, p), None),
        None => (
            Check::pass(
                NAME,
                format!("layers {} (defaults {:?})", l.names.join(", "), l.defaults),
            ),
            Some(l),
        ),
    }
}

/// Integrates `scan` at `pose` with quality 1 into `grid`, writable on `keys`.
fn integrate(
    cells: &dyn CellModel,
    grid: &mut TiledGrid,
    keys: &[TileKey],
    scan: &Scan,
    pose: &Pose2,
) -> Result<(), String> {
    let mut view = grid.view_mut(keys);
    match no_panic(|| cells.integrate(&mut view, &scan.view(), pose, 1.0)) {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(format!("error: {e}")),
        Err(p) => Err(p),
    }
}

fn footprint(cells: &dyn CellModel, scan: &Scan, pose: &Pose2) -> Result<Vec<TileKey>, String> {
    no_panic(|| cells.footprint(&scan.view(), pose, RESOLUTION))
}

/// A cell's indices.
type Cell = (i32, i32);

/// Per hit beam at least [`MIN_BEAM`] long: the cell of its end point and of its midpoint.
fn beam_cells(scan: &Scan, pose: &Pose2) -> Vec<(Cell, Cell)> {
    let v = scan.view();
    let cell = |x: f64, y: f64| {
        (
            (x / RESOLUTION).floor() as i32,
            (y / RESOLUTION).floor() as i32,
        )
    };
    let (ox, oy) = v.origin_in_world(pose);
    let (s, c) = pose.theta.sin_cos();
    v.hits()
        .filter(|b| b.range >= MIN_BEAM)
        .map(|b| {
            // As `scan_footprint` traces the beam.
            let (dx, dy) = (
                c * f64::from(b.dir_x) - s * f64::from(b.dir_y),
                s * f64::from(b.dir_x) + c * f64::from(b.dir_y),
            );
            let (wx, wy) = (ox + f64::from(b.range) * dx, oy + f64::from(b.range) * dy);
            (cell(wx, wy), cell(0.5 * (ox + wx), 0.5 * (oy + wy)))
        })
        .collect()
}

/// (end cells more occupied, midpoints freer) of one integrated scan.
fn evidence(grid: &TiledGrid, default: f32, beams: &[(Cell, Cell)]) -> (usize, usize) {
    let v = grid.view();
    let occupied = beams
        .iter()
        .filter(|(e, _)| v.get(0, e.0, e.1) > default)
        .count();
    // The midpoint's cell or one of its four neighbours: traversals differ in the cells
    // they step through (a supercover, Bresenham), not in the beam they follow.
    let free = beams
        .iter()
        .filter(|(_, m)| {
            [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|(dx, dy)| v.get(0, m.0 + dx, m.1 + dy) < default)
        })
        .count();
    (occupied, free)
}

/// Every value of the given tiles, layer by layer, as bits.
fn tile_bits(grid: &TiledGrid, keys: &[TileKey]) -> Vec<u32> {
    let v = grid.view();
    let mut out = Vec::new();
    for k in keys {
        for iy in k.ty * TILE_SIDE..(k.ty + 1) * TILE_SIDE {
            for ix in k.tx * TILE_SIDE..(k.tx + 1) * TILE_SIDE {
                for l in 0..v.layers() {
                    out.push(v.get(l, ix, iy).to_bits());
                }
            }
        }
    }
    out
}

/// Tiles of the square round the scan's end points (and the sensor), [`MARGIN`] wider.
fn area(scan: &Scan, pose: &Pose2) -> Vec<TileKey> {
    let v = scan.view();
    let (ox, oy) = v.origin_in_world(pose);
    let (mut x0, mut y0, mut x1, mut y1) = (ox, oy, ox, oy);
    for b in v.beams() {
        let (ex, ey) = v.end_point(b);
        let (wx, wy) = pose.transform_point(f64::from(ex), f64::from(ey));
        (x0, y0, x1, y1) = (x0.min(wx), y0.min(wy), x1.max(wx), y1.max(wy));
    }
    let side = RESOLUTION * TILE_SIDE as f64;
    let t = |x: f64| (x / side).floor() as i32;
    let (tx0, ty0, tx1, ty1) = (
        t(x0 - MARGIN),
        t(y0 - MARGIN),
        t(x1 + MARGIN),
        t(y1 + MARGIN),
    );
    (ty0..=ty1)
        .flat_map(|ty| (tx0..=tx1).map(move |tx| TileKey { tx, ty }))
        .collect()
}

fn marks_free_and_occupied(cells: &dyn CellModel, layout: &CellLayout, drive: &Drive) -> Check {
    const NAME: &str = "marks beams free, end points occupied";
    let default = layout.defaults[0];
    let (mut occupied, mut free, mut beams) = (0, 0, 0);
    for k in SCANS {
        let (scan, pose) = (drive.scan(k), drive.truth[k].pose);
        let keys = match footprint(cells, scan, &pose) {
            Ok(f) => f,
            Err(p) => return Check::fail(NAME, format!("footprint of scan {k}: {p}")),
        };
        let mut grid = TiledGrid::new(RESOLUTION, layout.defaults.clone());
        if let Err(e) = integrate(cells, &mut grid, &keys, scan, &pose) {
            return Check::fail(NAME, format!("scan {k}: {e}"));
        }
        if let Some(bad) = tile_bits(&grid, &keys)
            .chunks(layout.names.len())
            .map(|c| f32::from_bits(c[0]))
            .find(|o| !(0.0..=1.0).contains(o))
        {
            return Check::fail(
                NAME,
                format!("scan {k}: a cell's occupancy became {bad}, not a probability"),
            );
        }
        let b = beam_cells(scan, &pose);
        let (o, f) = evidence(&grid, default, &b);
        (occupied, free, beams) = (occupied + o, free + f, beams + b.len());
    }
    if beams == 0 {
        return Check::fail(NAME, "the simulated scans have no beams to measure");
    }
    let (fo, ff) = (occupied as f64 / beams as f64, free as f64 / beams as f64);
    Check::expect(
        NAME,
        fo >= EVIDENCE_FRACTION && ff >= EVIDENCE_FRACTION,
        format!(
            "after one noise-free scan at its true pose: {:.1} % of end cells above and {:.1} % \
             of beam midpoints below the default occupancy {default} ({beams} beams of {} scans; \
             each must reach {:.0} %)",
            100.0 * fo,
            100.0 * ff,
            SCANS.len(),
            100.0 * EVIDENCE_FRACTION
        ),
    )
}

fn writes_only_its_footprint(cells: &dyn CellModel, layout: &CellLayout, drive: &Drive) -> Check {
    const NAME: &str = "writes only its footprint";
    let (mut written, mut declared) = (0, 0);
    for k in SCANS {
        let (scan, pose) = (drive.scan(k), drive.truth[k].pose);
        let fp = match footprint(cells, scan, &pose) {
            Ok(f) => f,
            Err(p) => return Check::fail(NAME, format!("footprint of scan {k}: {p}")),
        };
        let mut all = area(scan, &pose);
        all.extend(fp.iter().copied());
        all.sort_unstable();
        all.dedup();
        let mut grid = TiledGrid::new(RESOLUTION, layout.defaults.clone());
        if let Err(e) = integrate(cells, &mut grid, &all, scan, &pose) {
            return Check::fail(NAME, format!("scan {k}: {e}"));
        }
        let defaults: Vec<u32> = layout.defaults.iter().map(|d| d.to_bits()).collect();
        let changed: Vec<TileKey> = all
            .iter()
            .copied()
            .filter(|key| {
                tile_bits(&grid, &[*key])
                    .chunks(defaults.len())
                    .any(|c| c != defaults.as_slice())
            })
            .collect();
        let outside: Vec<&TileKey> = changed.iter().filter(|t| !fp.contains(t)).collect();
        if !outside.is_empty() {
            return Check::fail(
                NAME,
                format!(
                    "scan {k}: wrote {} tile(s) outside the {} of its footprint, e.g. {:?} \
                     (the host lets a model write only its footprint: those writes are lost)",
                    outside.len(),
                    fp.len(),
                    outside[0]
                ),
            );
        }
        written += changed.len();
        declared += fp.len();
    }
    Check::pass(
        NAME,
        format!(
            "{written} tiles written of the {declared} declared ({} scans, each free to write \
             {MARGIN} m round its end points)",
            SCANS.len()
        ),
    )
}

fn deterministic(
    plugins: &dyn Plugins,
    name: &str,
    cells: &dyn CellModel,
    layout: &CellLayout,
    drive: &Drive,
) -> Check {
    const NAME: &str = "same input, same cells";
    let again = match cell_model(plugins, name) {
        Ok(c) => c,
        Err(e) => return Check::fail(NAME, e),
    };
    let mut keys = Vec::new();
    let mut grids = Vec::new();
    for c in [cells, &*again, cells] {
        let mut grid = TiledGrid::new(RESOLUTION, layout.defaults.clone());
        for k in SCANS {
            let (scan, pose) = (drive.scan(k), drive.truth[k].pose);
            let fp = match footprint(c, scan, &pose) {
                Ok(f) => f,
                Err(p) => return Check::fail(NAME, p),
            };
            if let Err(e) = integrate(c, &mut grid, &fp, scan, &pose) {
                return Check::fail(NAME, format!("scan {k}: {e}"));
            }
            keys.extend(fp);
        }
        grids.push(grid);
    }
    keys.sort_unstable();
    keys.dedup();
    let bits: Vec<Vec<u32>> = grids.iter().map(|g| tile_bits(g, &keys)).collect();
    Check::expect(
        NAME,
        bits[0] == bits[1] && bits[1] == bits[2],
        if bits[0] == bits[1] && bits[1] == bits[2] {
            format!(
                "{} scans into three grids (same instance twice, a new one with the same seed): \
                 {} tiles bit-identical",
                SCANS.len(),
                keys.len()
            )
        } else {
            "the same scans at the same poses gave different cells".to_owned()
        },
    )
}

fn repeats_confirm(cells: &dyn CellModel, layout: &CellLayout, drive: &Drive) -> Check {
    const NAME: &str = "a repeated scan confirms itself";
    let default = layout.defaults[0];
    let (mut kept, mut total) = (0, 0);
    for k in SCANS {
        let (scan, pose) = (drive.scan(k), drive.truth[k].pose);
        let fp = match footprint(cells, scan, &pose) {
            Ok(f) => f,
            Err(p) => return Check::fail(NAME, p),
        };
        let mut grid = TiledGrid::new(RESOLUTION, layout.defaults.clone());
        if let Err(e) = integrate(cells, &mut grid, &fp, scan, &pose) {
            return Check::fail(NAME, format!("scan {k}: {e}"));
        }
        let once = grid.clone();
        if let Err(e) = integrate(cells, &mut grid, &fp, scan, &pose) {
            return Check::fail(NAME, format!("scan {k}, again: {e}"));
        }
        let (v1, v2) = (once.view(), grid.view());
        for (e, m) in beam_cells(scan, &pose) {
            let (e1, e2) = (v1.get(0, e.0, e.1), v2.get(0, e.0, e.1));
            if e1 > default {
                total += 1;
                kept += usize::from(e2 >= e1);
            }
            let (m1, m2) = (v1.get(0, m.0, m.1), v2.get(0, m.0, m.1));
            if m1 < default {
                total += 1;
                kept += usize::from(m2 <= m1);
            }
        }
    }
    let f = if total == 0 {
        0.0
    } else {
        kept as f64 / total as f64
    };
    Check::expect(
        NAME,
        f >= 0.95,
        format!(
            "integrating each scan a second time left {:.1} % of its {total} occupied end cells \
             and free midpoints at least as sure (must reach 95 %)",
            100.0 * f
        ),
    )
}

fn degenerate_input(cells: &dyn CellModel, layout: &CellLayout, drive: &Drive) -> Check {
    const NAME: &str = "survives degenerate input";
    let k = SCANS[0];
    let (scan, pose) = (drive.scan(k), drive.truth[k].pose);
    let r = &drive.readings[k];
    let blank = vec![r.range_max + 1.0; r.ranges.len()];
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
    let nan = Pose2::new(f64::NAN, pose.y, pose.theta);
    let near = area(scan, &pose);
    let mut notes = Vec::new();
    for (what, s, p, writable) in [
        ("a scan without hits", &no_hits, pose, None),
        ("a NaN pose", scan, nan, None),
        ("a grid it may not write", scan, pose, Some(Vec::new())),
    ] {
        let keys = match writable {
            Some(k) => k,
            None => match footprint(cells, s, &p) {
                Ok(mut f) => {
                    // Bounded whatever the pose: a footprint is what the host allocates.
                    if f.len() > 100_000 {
                        return Check::fail(
                            NAME,
                            format!("{what}: a footprint of {} tiles", f.len()),
                        );
                    }
                    f.extend(near.iter().copied());
                    f
                }
                Err(e) => return Check::fail(NAME, format!("{what}: footprint {e}")),
            },
        };
        let mut grid = TiledGrid::new(RESOLUTION, layout.defaults.clone());
        let mut view = grid.view_mut(&keys);
        match no_panic(|| cells.integrate(&mut view, &s.view(), &p, 1.0)) {
            Err(e) => return Check::fail(NAME, format!("{what}: {e}")),
            Ok(Err(e)) => notes.push(format!("{what}: error ({e})")),
            Ok(Ok(())) => notes.push(format!("{what}: ok")),
        }
        if tile_bits(&grid, &keys)
            .iter()
            .any(|b| !f32::from_bits(*b).is_finite())
        {
            return Check::fail(NAME, format!("{what}: wrote a non-finite value"));
        }
    }
    Check::pass(NAME, notes.join("; "))
}
