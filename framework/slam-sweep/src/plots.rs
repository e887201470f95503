//! Report plots, each as PNG and SVG (plotters): error bars per pipeline and dataset,
//! trajectories on the map against ground truth, error over distance (or time), and time
//! per scan.
//!
//! Text needs a TrueType font. It is looked up at run time in the usual system places;
//! without one the plots are drawn without text (and the report says so).

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use slam_core::StampedPose;

use crate::record::{METRICS, Status};
use crate::report::{Merged, mean_std};

const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/freefont/FreeSans.ttf",
];

/// Registers a system font as plotters' `sans-serif` once; false when there is none.
pub fn have_font() -> bool {
    static FONT: OnceLock<bool> = OnceLock::new();
    *FONT.get_or_init(|| {
        let dirs: Vec<String> = std::env::var("SLAM_PLOT_FONT")
            .ok()
            .into_iter()
            .chain(FONT_CANDIDATES.iter().map(|s| s.to_string()))
            .collect();
        for p in dirs {
            if let Ok(bytes) = std::fs::read(&p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

const COLORS: &[RGBColor] = &[
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(0, 0, 128),
    RGBColor(128, 0, 0),
    RGBColor(0, 100, 0),
    RGBColor(255, 187, 120),
    RGBColor(152, 223, 138),
    RGBColor(197, 176, 213),
];

fn color(i: usize) -> RGBColor {
    COLORS[i % COLORS.len()]
}

type R = Result<(), String>;

fn e<E: std::fmt::Display>(x: E) -> String {
    x.to_string()
}

/// Per category: mean and standard deviation, if any.
type BarValues = Vec<Option<(f64, f64)>>;

/// Grouped values with error bars: categories on x, one series per column.
struct Bars {
    title: String,
    y_label: String,
    categories: Vec<String>,
    /// (series, per category: (mean, std)).
    series: Vec<(String, BarValues)>,
}

/// The upper corner over the third of the categories whose bars reach least high, so that the
/// legend hides as few points as possible.
fn legend_position(b: &Bars) -> SeriesLabelPosition {
    let n = b.categories.len().max(1);
    let height = |ci: usize| {
        b.series
            .iter()
            .filter_map(|(_, v)| v.get(ci).copied().flatten())
            .map(|(m, s)| m + s)
            .fold(0.0_f64, f64::max)
    };
    let third = |k: usize| {
        (k * n / 3..((k + 1) * n).div_ceil(3).max(k * n / 3 + 1))
            .filter(|&ci| ci < n)
            .map(height)
            .fold(0.0_f64, f64::max)
    };
    let (left, middle, right) = (third(0), third(1), third(2));
    if middle < left && middle < right {
        SeriesLabelPosition::UpperMiddle
    } else if left < right {
        SeriesLabelPosition::UpperLeft
    } else {
        SeriesLabelPosition::UpperRight
    }
}

fn draw_bars<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, b: &Bars, text: bool) -> R {
    root.fill(&WHITE).map_err(e)?;
    let ymax = b
        .series
        .iter()
        .flat_map(|(_, v)| v.iter().flatten().map(|(m, s)| m + s))
        .fold(0.0_f64, f64::max)
        .max(1e-9)
        * 1.15;
    let n = b.categories.len().max(1);
    let mut builder = ChartBuilder::on(root);
    builder.margin(12);
    if text {
        builder
            .caption(&b.title, ("sans-serif", 18))
            .x_label_area_size(40)
            .y_label_area_size(60);
    }
    let mut chart = builder
        .build_cartesian_2d(-0.5..(n as f64 - 0.5), 0.0..ymax)
        .map_err(e)?;
    let cats = b.categories.clone();
    let label = move |x: &f64| {
        let i = x.round();
        if (x - i).abs() < 1e-6 && i >= 0.0 {
            cats.get(i as usize).cloned().unwrap_or_default()
        } else {
            String::new()
        }
    };
    let mut mesh = chart.configure_mesh();
    mesh.disable_x_mesh();
    if text {
        mesh.x_labels(n * 2 + 1)
            .x_label_formatter(&label)
            .y_desc(b.y_label.as_str());
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw().map_err(e)?;
    let k = b.series.len().max(1) as f64;
    let width = 0.7 / k;
    for (si, (name, values)) in b.series.iter().enumerate() {
        let c = color(si);
        let x_of = |ci: usize| ci as f64 - 0.35 + width * (si as f64 + 0.5);
        let points: Vec<(f64, f64, f64)> = values
            .iter()
            .enumerate()
            .filter_map(|(ci, v)| v.map(|(m, s)| (x_of(ci), m, s)))
            .collect();
        let series = chart
            .draw_series(points.iter().map(|&(x, m, s)| {
                ErrorBar::new_vertical(x, (m - s).max(0.0), m, m + s, c.filled(), 8)
            }))
            .map_err(e)?;
        if text {
            series
                .label(name.as_str())
                .legend(move |(x, y)| Circle::new((x + 8, y), 4, c.filled()));
        }
        chart
            .draw_series(
                points
                    .iter()
                    .map(|&(x, m, _)| Circle::new((x, m), 4, c.filled())),
            )
            .map_err(e)?;
    }
    if text {
        chart
            .configure_series_labels()
            .position(legend_position(b))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)
}

/// Trajectories on the map of one run, against ground truth.
struct TrajPlot {
    title: String,
    /// Occupied cells (world x, y) and the cell size.
    occupied: Vec<(f64, f64)>,
    cell: f64,
    ground_truth: Vec<(f64, f64)>,
    trajectories: Vec<(String, Vec<(f64, f64)>)>,
}

/// The region of the world a trajectory plot shows, `(x0, x1, y0, y1)`: every trajectory
/// and the ground truth, and the map around them. Map cells far from the paths (a beam
/// through a window, a reflection) and the few outermost cells near them are left out, so
/// that they do not shrink the paths into a corner.
fn frame(t: &TrajPlot) -> (f64, f64, f64, f64) {
    let bbox = |pts: &mut dyn Iterator<Item = (f64, f64)>| {
        pts.fold(None, |b: Option<(f64, f64, f64, f64)>, (x, y)| {
            Some(match b {
                None => (x, x, y, y),
                Some((x0, x1, y0, y1)) => (x0.min(x), x1.max(x), y0.min(y), y1.max(y)),
            })
        })
    };
    let finite = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let paths = bbox(
        &mut t
            .ground_truth
            .iter()
            .chain(t.trajectories.iter().flat_map(|(_, v)| v))
            .filter(finite)
            .copied(),
    );
    let cells: Vec<(f64, f64)> = t.occupied.iter().filter(finite).copied().collect();
    let Some((mut x0, mut x1, mut y0, mut y1)) = paths.or_else(|| bbox(&mut cells.iter().copied()))
    else {
        return (-1.0, 1.0, -1.0, 1.0);
    };
    if paths.is_some() {
        // Walls seen from the paths are within a few metres of them in a building.
        let reach = (0.25 * (x1 - x0).max(y1 - y0)).max(2.0);
        let near: Vec<(f64, f64)> = cells
            .iter()
            .filter(|(x, y)| {
                *x >= x0 - reach && *x <= x1 + reach && *y >= y0 - reach && *y <= y1 + reach
            })
            .copied()
            .collect();
        if !near.is_empty() {
            // Quantiles rather than extremes: a wall is hundreds of cells, a stray hit one.
            let range = |mut v: Vec<f64>| {
                v.sort_by(f64::total_cmp);
                let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
                (at(0.005), at(0.995))
            };
            let (cx0, cx1) = range(near.iter().map(|p| p.0).collect());
            let (cy0, cy1) = range(near.iter().map(|p| p.1).collect());
            (x0, x1, y0, y1) = (x0.min(cx0), x1.max(cx1), y0.min(cy0), y1.max(cy1));
        }
    }
    let pad = t.cell.max(0.0) + 0.02 * (x1 - x0).max(y1 - y0);
    (x0 - pad, x1 + pad, y0 - pad, y1 + pad)
}

/// Pixel rows of the legend below a trajectory plot: one per line drawn.
const LEGEND_ROW: u32 = 20;

/// The legend's entries: the ground truth when there is one, then each trajectory.
fn legend_entries(t: &TrajPlot) -> Vec<(String, RGBColor)> {
    let gt = (!t.ground_truth.is_empty()).then(|| ("ground truth".to_owned(), BLACK));
    gt.into_iter()
        .chain(
            t.trajectories
                .iter()
                .enumerate()
                .map(|(i, (name, _))| (name.clone(), color(i))),
        )
        .collect()
}

fn draw_trajectories<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    t: &TrajPlot,
    text: bool,
) -> R {
    root.fill(&WHITE).map_err(e)?;
    // The legend goes under the plot, so that it never hides a trajectory.
    let entries = if text { legend_entries(t) } else { Vec::new() };
    let (_, height) = root.dim_in_pixel();
    let legend_height = if entries.is_empty() {
        0
    } else {
        (LEGEND_ROW * entries.len() as u32 + 10).min(height / 2)
    };
    let (plot, legend) = root.split_vertically((height - legend_height) as i32);
    let (x0, x1, y0, y1) = frame(t);
    // Equal scales on both axes: widen the narrower range.
    let (w, h) = plot.dim_in_pixel();
    let span = ((x1 - x0) / w as f64).max((y1 - y0) / h as f64).max(1e-6);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let (hx, hy) = (span * w as f64 / 2.0, span * h as f64 / 2.0);
    let mut builder = ChartBuilder::on(&plot);
    builder.margin(10);
    if text {
        builder
            .caption(&t.title, ("sans-serif", 18))
            .x_label_area_size(30)
            .y_label_area_size(40);
    }
    let mut chart = builder
        .build_cartesian_2d((cx - hx)..(cx + hx), (cy - hy)..(cy + hy))
        .map_err(e)?;
    let mut mesh = chart.configure_mesh();
    mesh.light_line_style(WHITE);
    if !text {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw().map_err(e)?;
    let half = t.cell / 2.0;
    // Cells outside the frame would be drawn over the axes.
    let inside =
        |&&(x, y): &&(f64, f64)| (x - cx).abs() + half <= hx && (y - cy).abs() + half <= hy;
    chart
        .draw_series(t.occupied.iter().filter(inside).map(|&(x, y)| {
            Rectangle::new(
                [(x - half, y - half), (x + half, y + half)],
                RGBColor(90, 90, 90).filled(),
            )
        }))
        .map_err(e)?;
    if !t.ground_truth.is_empty() {
        chart
            .draw_series(LineSeries::new(
                t.ground_truth.clone(),
                BLACK.stroke_width(2),
            ))
            .map_err(e)?;
    }
    for (i, (_, pts)) in t.trajectories.iter().enumerate() {
        chart
            .draw_series(LineSeries::new(pts.clone(), color(i).stroke_width(2)))
            .map_err(e)?;
    }
    for (i, (name, c)) in entries.iter().enumerate() {
        let y = 5 + LEGEND_ROW as i32 * i as i32 + LEGEND_ROW as i32 / 2;
        legend
            .draw(&PathElement::new(vec![(50, y), (80, y)], c.stroke_width(2)))
            .map_err(e)?;
        legend
            .draw_text(
                name,
                &("sans-serif", 14).into_font().color(&BLACK).pos(
                    plotters::style::text_anchor::Pos::new(
                        plotters::style::text_anchor::HPos::Left,
                        plotters::style::text_anchor::VPos::Center,
                    ),
                ),
                (90, y),
            )
            .map_err(e)?;
    }
    root.present().map_err(e)
}

/// Error along a trajectory, one line per column.
struct Lines {
    title: String,
    x_label: String,
    y_label: String,
    series: Vec<(String, Vec<(f64, f64)>)>,
}

fn draw_lines<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, l: &Lines, text: bool) -> R {
    root.fill(&WHITE).map_err(e)?;
    let pts = l.series.iter().flat_map(|(_, v)| v);
    let xmax = pts.clone().map(|p| p.0).fold(0.0_f64, f64::max).max(1e-9);
    let xmin = pts.clone().map(|p| p.0).fold(xmax, f64::min);
    let ymax = pts.map(|p| p.1).fold(0.0_f64, f64::max).max(1e-9) * 1.1;
    let mut builder = ChartBuilder::on(root);
    builder.margin(12);
    if text {
        builder
            .caption(&l.title, ("sans-serif", 18))
            .x_label_area_size(40)
            .y_label_area_size(60);
    }
    let mut chart = builder
        .build_cartesian_2d(xmin..xmax, 0.0..ymax)
        .map_err(e)?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc(l.x_label.as_str()).y_desc(l.y_label.as_str());
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw().map_err(e)?;
    for (i, (name, v)) in l.series.iter().enumerate() {
        let c = color(i);
        let s = chart
            .draw_series(LineSeries::new(v.clone(), c.stroke_width(1)))
            .map_err(e)?;
        if text {
            s.label(name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c));
        }
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)
}

/// Draws with both backends: `dir/stem.png` and `dir/stem.svg`.
macro_rules! both {
    ($dir:expr, $stem:expr, $size:expr, $draw:ident, $data:expr, $out:expr) => {{
        let text = have_font();
        let png = $dir.join(format!("{}.png", $stem));
        let svg = $dir.join(format!("{}.svg", $stem));
        {
            let root = BitMapBackend::new(&png, $size).into_drawing_area();
            $draw(&root, $data, text).map_err(|x| format!("{}: {x}", png.display()))?;
        }
        {
            let root = SVGBackend::new(&svg, $size).into_drawing_area();
            $draw(&root, $data, text).map_err(|x| format!("{}: {x}", svg.display()))?;
        }
        $out.push(format!("{}.png", $stem));
        $out.push(format!("{}.svg", $stem));
    }};
}

fn file_stem(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect()
}

/// Reads `map.pgm` + `map.yaml` of a run into occupied cell centres, subsampled to keep
/// the plot light.
fn read_map(dir: &Path) -> Option<(Vec<(f64, f64)>, f64)> {
    let (map, _) = slam_io::read_map_server(&dir.join("map.yaml")).ok()?;
    let (w, h, res) = (map.width, map.height, map.resolution);
    let stride = ((w * h) as f64 / 250_000.0).sqrt().ceil().max(1.0) as usize;
    let mut occ = Vec::new();
    for j in (0..h).step_by(stride) {
        for i in (0..w).step_by(stride) {
            // Occupied as map_server reads the trinary image (unknown cells are NaN).
            if map.cells[j * w + i] >= 0.5 {
                let x = map.origin_x + (i as f64 + 0.5) * res;
                let y = map.origin_y + (j as f64 + 0.5) * res;
                occ.push((x, y));
            }
        }
    }
    Some((occ, res * stride as f64))
}

fn xy(poses: &[StampedPose]) -> Vec<(f64, f64)> {
    poses.iter().map(|p| (p.pose.x, p.pose.y)).collect()
}

/// A row of `errors_<trajectory>.tsv`: time, distance travelled (`nan` for relations), error.
type ErrorRow = (f64, f64, f64);

/// `errors_<trajectory>.tsv` of a run: `time distance error` rows (distance may be `nan`).
fn read_errors(path: &Path) -> Vec<ErrorRow> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .filter_map(|x| x.parse().ok())
                .collect();
            (v.len() == 3).then(|| (v[0], v[1], v[2]))
        })
        .collect()
}

/// The lines of an error-along-trajectory plot from each column's `(time, distance, error)`
/// rows: x is the distance travelled, or the time since the column's first stamp, and each
/// line runs in order of x (relations come in the order of their file, not of time).
fn error_series(
    errors: Vec<(String, Vec<ErrorRow>)>,
    x_is_distance: bool,
) -> Vec<(String, Vec<(f64, f64)>)> {
    errors
        .into_iter()
        .map(|(c, v)| {
            let t0 = v.iter().map(|x| x.0).fold(f64::INFINITY, f64::min);
            let mut pts: Vec<(f64, f64)> = v
                .iter()
                .map(|&(t, dist, err)| (if x_is_distance { dist } else { t - t0 }, err))
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            (c, pts)
        })
        .collect()
}

/// Writes every plot of a report into `dir`; returns the file names.
pub fn write_plots(m: &Merged, dir: &Path) -> Result<Vec<String>, String> {
    std::fs::create_dir_all(dir).map_err(|x| format!("{}: {x}", dir.display()))?;
    let mut out = Vec::new();
    let columns = m.columns();
    let datasets = m.datasets();
    // Error bars per metric.
    for metric in m.present_metrics() {
        if metric.key == "length" || metric.key == "gt_length" {
            continue;
        }
        let cells = m.cells(metric.key);
        let series = columns
            .iter()
            .map(|c| {
                let v = datasets
                    .iter()
                    .map(|d| {
                        cells
                            .get(&(d.clone(), c.clone()))
                            .filter(|(v, _)| !v.is_empty())
                            .map(|(v, _)| mean_std(v))
                    })
                    .collect();
                (c.clone(), v)
            })
            .collect();
        let bars = Bars {
            title: format!("{} (mean ± std over seeds)", metric.title),
            y_label: format!("{} [{}]", metric.key, metric.unit),
            categories: datasets.clone(),
            series,
        };
        both!(
            dir,
            format!("errorbars_{}", metric.key),
            (900, 520),
            draw_bars,
            &bars,
            out
        );
    }
    // Time per scan per run column.
    let mut tcols: Vec<String> = Vec::new();
    for r in &m.planned {
        let c = m.run_column(r);
        if !tcols.contains(&c) {
            tcols.push(c);
        }
    }
    let series = tcols
        .iter()
        .map(|c| {
            let v = datasets
                .iter()
                .map(|d| {
                    let vals: Vec<f64> = m
                        .records
                        .iter()
                        .filter(|(r, _)| &r.run.dataset == d && &m.run_column(&r.run) == c)
                        .filter_map(|(r, _)| r.seconds_per_scan.map(|x| x * 1e3))
                        .collect();
                    (!vals.is_empty()).then(|| mean_std(&vals))
                })
                .collect();
            (c.clone(), v)
        })
        .collect();
    let bars = Bars {
        title: "Time per processed scan (mean ± std over seeds)".into(),
        y_label: "ms per scan".into(),
        categories: datasets.clone(),
        series,
    };
    if !m.records.is_empty() {
        both!(dir, "time_per_scan", (900, 520), draw_bars, &bars, out);
    }
    // Per dataset: trajectories on the map, and error along the trajectory, for the first
    // successful run (lowest seed) of each column.
    for d in &datasets {
        let mut trajectories = Vec::new();
        let mut errors_x_is_distance = true;
        let mut errors = Vec::new();
        let mut map: Option<(Vec<(f64, f64)>, f64)> = None;
        let mut ground_truth = Vec::new();
        for c in &columns {
            let first = m.records.iter().find_map(|(r, dir)| {
                if &r.run.dataset != d || r.status != Status::Ok {
                    return None;
                }
                r.run
                    .trajectories
                    .iter()
                    .find(|t| &m.column(&r.run, t) == c)
                    .map(|t| (r, dir, t.clone()))
            });
            let Some((rec, rdir, t)) = first else {
                continue;
            };
            let file = crate::spec::Trajectory::parse(&t).map_or("trajectory.tum", |x| x.file());
            if let Ok(p) = slam_io::read_tum(&rdir.join(file)) {
                trajectories.push((format!("{c} (seed {})", rec.run.seed), xy(&p)));
            }
            if map.is_none() {
                map = read_map(rdir);
            }
            if ground_truth.is_empty() {
                let gt = rec
                    .run
                    .ground_truth
                    .as_ref()
                    .map(std::path::PathBuf::from)
                    .unwrap_or_else(|| rdir.join("ground_truth.tum"));
                if let Ok(p) = slam_io::read_tum(&gt) {
                    ground_truth = xy(&p);
                }
            }
            let errs = read_errors(&rdir.join(format!("errors_{t}.tsv")));
            if !errs.is_empty() {
                if errs.iter().any(|e| !e.1.is_finite()) {
                    errors_x_is_distance = false;
                }
                errors.push((c.clone(), errs));
            }
        }
        if trajectories.is_empty() {
            continue;
        }
        let (occupied, cell) = map.unwrap_or((Vec::new(), 0.05));
        let tp = TrajPlot {
            title: format!("{d}: trajectories on the map"),
            occupied,
            cell,
            ground_truth,
            trajectories,
        };
        both!(
            dir,
            format!("trajectories_{}", file_stem(d)),
            (800, 800),
            draw_trajectories,
            &tp,
            out
        );
        if !errors.is_empty() {
            let metric_name = if errors_x_is_distance {
                "ATE translational error"
            } else {
                "relation translational error"
            };
            let lines = Lines {
                title: format!("{d}: {metric_name}"),
                x_label: if errors_x_is_distance {
                    "distance travelled [m]".into()
                } else {
                    "time since start [s]".into()
                },
                y_label: "error [m]".into(),
                series: error_series(errors, errors_x_is_distance),
            };
            both!(
                dir,
                format!("error_along_{}", file_stem(d)),
                (900, 520),
                draw_lines,
                &lines,
                out
            );
        }
    }
    let _ = METRICS;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bars(heights: &[f64]) -> Bars {
        Bars {
            title: String::new(),
            y_label: String::new(),
            categories: heights.iter().map(|h| h.to_string()).collect(),
            series: vec![(
                "a".into(),
                heights.iter().map(|&h| Some((h, 0.0))).collect(),
            )],
        }
    }

    #[test]
    fn errors_are_plotted_in_order_along_the_trajectory() {
        // Relations are stored in the order of their file; ATE rows carry a distance.
        let relations = vec![
            (105.0, f64::NAN, 0.3),
            (101.0, f64::NAN, 0.1),
            (103.0, f64::NAN, 0.2),
            (101.0, f64::NAN, 0.15),
        ];
        let by_time = error_series(vec![("A".into(), relations)], false);
        let xs: Vec<f64> = by_time[0].1.iter().map(|p| p.0).collect();
        // From the first stamp, not the first row, and never back in time.
        assert_eq!(xs, vec![0.0, 0.0, 2.0, 4.0]);
        assert_eq!(by_time[0].1[2], (2.0, 0.2));
        let ate = vec![(3.0, 2.5, 0.05), (1.0, 0.5, 0.01), (2.0, 1.5, 0.02)];
        let by_distance = error_series(vec![("B".into(), ate)], true);
        assert_eq!(
            by_distance[0].1,
            vec![(0.5, 0.01), (1.5, 0.02), (2.5, 0.05)]
        );
    }

    #[test]
    fn the_trajectory_plot_frames_the_paths_and_their_walls_not_stray_hits() {
        // A 10 m × 5 m loop inside walls 1 m away, and one hit 50 m off.
        let step = |a: f64, b: f64| {
            (0..=((b - a) / 0.05).round() as usize).map(move |i| a + 0.05 * i as f64)
        };
        let mut occupied: Vec<(f64, f64)> = Vec::new();
        for y in step(-1.0, 6.0) {
            occupied.push((-1.0, y));
            occupied.push((11.0, y));
        }
        for x in step(-1.0, 11.0) {
            occupied.push((x, -1.0));
            occupied.push((x, 6.0));
        }
        occupied.push((60.0, 40.0));
        let lap = vec![(0.0, 0.0), (10.0, 0.0), (10.0, 5.0), (0.0, 5.0), (0.0, 0.0)];
        let t = TrajPlot {
            title: String::new(),
            occupied,
            cell: 0.05,
            ground_truth: lap.clone(),
            trajectories: vec![("A".into(), lap.iter().map(|p| (p.0 + 0.2, p.1)).collect())],
        };
        let (x0, x1, y0, y1) = frame(&t);
        assert!(
            x0 <= -1.0 && x1 >= 11.0 && y0 <= -1.0 && y1 >= 6.0,
            "{:?}",
            (x0, x1, y0, y1)
        );
        assert!(
            x0 > -2.0 && x1 < 12.0 && y0 > -2.0 && y1 < 7.0,
            "{:?}",
            (x0, x1, y0, y1)
        );
        // Without paths the map is all there is to frame.
        let empty = TrajPlot {
            ground_truth: Vec::new(),
            trajectories: Vec::new(),
            ..t
        };
        assert!(frame(&empty).1 >= 60.0);
    }

    #[test]
    fn the_legend_goes_over_the_lowest_third() {
        assert!(matches!(
            legend_position(&bars(&[5.0, 0.1, 4.0])),
            SeriesLabelPosition::UpperMiddle
        ));
        assert!(matches!(
            legend_position(&bars(&[0.1, 2.0, 4.0])),
            SeriesLabelPosition::UpperLeft
        ));
        assert!(matches!(
            legend_position(&bars(&[3.0, 2.0, 0.5])),
            SeriesLabelPosition::UpperRight
        ));
        assert!(matches!(
            legend_position(&bars(&[1.0])),
            SeriesLabelPosition::UpperRight
        ));
    }
}
