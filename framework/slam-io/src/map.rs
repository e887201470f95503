//! Map outputs: ROS `map_server` PGM + YAML (trinary, as `map_saver` writes) and an RGB PNG
//! preview with trajectories drawn on it.

use crate::{IoError, atomic_write, atomic_write_with};
use image::{ExtendedColorType, ImageEncoder, ImageFormat, Rgb, RgbImage};
use slam_core::Pose2;
use slam_core::grid::Raster;
use slam_core::rounding::round_to_u8;
use std::io::Cursor;
use std::path::Path;

/// An occupancy grid for output. Cell (i, j) is `cells[j * width + i]` and covers world
/// x ∈ [origin_x + i·res, origin_x + (i+1)·res), y ∈ [origin_y + j·res, origin_y + (j+1)·res):
/// row 0 is the lowest y. Values are occupancy probabilities in [0, 1]; NaN means unknown.
#[derive(Clone, Debug, PartialEq)]
pub struct OccupancyImage {
    pub width: usize,
    pub height: usize,
    pub resolution: f64,
    pub origin_x: f64,
    pub origin_y: f64,
    pub cells: Vec<f32>,
}

/// A grid's output raster as an image: the same cells, moved, not copied.
impl From<Raster> for OccupancyImage {
    fn from(r: Raster) -> Self {
        OccupancyImage {
            width: r.width,
            height: r.height,
            resolution: r.resolution,
            origin_x: r.origin_x,
            origin_y: r.origin_y,
            cells: r.cells,
        }
    }
}

/// `map_saver`'s thresholds, written to the YAML too.
const OCCUPIED_THRESH: f32 = 0.65;
const FREE_THRESH: f32 = 0.196;

impl OccupancyImage {
    fn validate(&self, path: &Path) -> Result<(), IoError> {
        let bad = |m: String| Err(IoError::format(path, m));
        if self.width == 0 || self.height == 0 {
            return bad(format!("map is empty ({}×{})", self.width, self.height));
        }
        if self.width.checked_mul(self.height) != Some(self.cells.len()) {
            return bad(format!(
                "map has {} cells but is {}×{}",
                self.cells.len(),
                self.width,
                self.height
            ));
        }
        if u32::try_from(self.width).is_err() || u32::try_from(self.height).is_err() {
            return bad(format!(
                "map of {}×{} cells is too large for an image",
                self.width, self.height
            ));
        }
        if !(self.resolution.is_finite() && self.resolution > 0.0) {
            return bad(format!(
                "map resolution {} is not positive",
                self.resolution
            ));
        }
        if !(self.origin_x.is_finite() && self.origin_y.is_finite()) {
            return bad("map origin is not finite".into());
        }
        Ok(())
    }

    /// Value of the cell shown in image row `r` (row 0 = top = highest y), column `i`.
    fn at_image(&self, i: usize, r: usize) -> f32 {
        self.cells[(self.height - 1 - r) * self.width + i]
    }
}

/// `map_saver` trinary value: 0 occupied, 254 free, 205 unknown (and in-between).
fn trinary(p: f32) -> u8 {
    if p >= OCCUPIED_THRESH {
        0
    } else if p <= FREE_THRESH {
        254
    } else {
        205 // also NaN: comparisons with NaN are false
    }
}

/// How a map_server image encodes occupancy: its YAML's `mode` key (ROS `map_server` and
/// nav2's `nav2_map_server` read all three).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MapMode {
    /// `map_saver`'s three grey levels: occupied, free, unknown. Probabilities are lost.
    Trinary,
    /// Grey level 255·(1 − p), alpha 0 where unknown (a grey+alpha PNG: PGM has no alpha);
    /// map_server maps p between the thresholds linearly to 0–99.
    Scale,
    /// The occupancy percentage itself, round(100·p), 255 where unknown (nav2: ≥ 101 is
    /// unknown; ROS map_server: 255 is −1 as a signed byte): probabilities to 0.5 %.
    Raw,
}

impl MapMode {
    pub const ALL: [MapMode; 3] = [MapMode::Trinary, MapMode::Scale, MapMode::Raw];

    /// The YAML's `mode` value.
    pub fn name(self) -> &'static str {
        match self {
            MapMode::Trinary => "trinary",
            MapMode::Scale => "scale",
            MapMode::Raw => "raw",
        }
    }

    pub fn from_name(name: &str) -> Option<MapMode> {
        MapMode::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The image file's extension: `png` for scale (it needs an alpha channel), else `pgm`.
    pub fn extension(self) -> &'static str {
        match self {
            MapMode::Scale => "png",
            MapMode::Trinary | MapMode::Raw => "pgm",
        }
    }
}

/// Scale mode's grey level of occupancy `p` (not NaN).
fn scale_grey(p: f32) -> u8 {
    round_to_u8(255.0 * (1.0 - p.clamp(0.0, 1.0)))
}

/// The occupancy map_server reads from a grey level (no `negate`), as f64.
fn scale_probability(grey: u8) -> f64 {
    (255.0 - f64::from(grey)) / 255.0
}

/// The map as map_server would read it back after [`write_map_server_mode`] in scale mode:
/// each known cell quantised to the image's 256 grey levels, exactly the values
/// [`read_map_server`] returns for that file (NaN stays unknown). A localizer given a map
/// from memory (a saved state) uses it to read the very map a `--map` of the export reads.
pub fn as_read_from_scale(map: &OccupancyImage) -> OccupancyImage {
    let cells = map
        .cells
        .iter()
        .map(|&p| {
            if p.is_nan() {
                f32::NAN
            } else {
                scale_probability(scale_grey(p)) as f32
            }
        })
        .collect();
    OccupancyImage {
        cells,
        ..map.clone()
    }
}

/// Raw mode's value of an unknown cell.
const RAW_UNKNOWN: u8 = 255;

/// Writes `dir/stem.pgm` (binary P5, top row = highest y) and `dir/stem.yaml` for ROS
/// `map_server`, trinary as `map_saver` writes them, both atomically.
pub fn write_map_server(dir: &Path, stem: &str, map: &OccupancyImage) -> Result<(), IoError> {
    write_map_server_mode(dir, stem, map, MapMode::Trinary)
}

/// Writes `dir/stem.{pgm|png}` and `dir/stem.yaml` in the given map_server mode, both
/// atomically; the image's top row is the highest y.
pub fn write_map_server_mode(
    dir: &Path,
    stem: &str,
    map: &OccupancyImage,
    mode: MapMode,
) -> Result<(), IoError> {
    let image_name = format!("{stem}.{}", mode.extension());
    let image_path = dir.join(&image_name);
    let yaml_path = dir.join(format!("{stem}.yaml"));
    if stem.is_empty() || stem.contains(['/', '\\', '\n', ':', '#']) {
        return Err(IoError::format(
            &yaml_path,
            format!("unusable map name '{stem}'"),
        ));
    }
    map.validate(&image_path)?;
    match mode {
        MapMode::Trinary | MapMode::Raw => {
            let px = |p: f32| match mode {
                MapMode::Trinary => trinary(p),
                _ if p.is_nan() => RAW_UNKNOWN,
                _ => (100.0 * p.clamp(0.0, 1.0)).round() as u8,
            };
            // Binary P5 with the header `image`'s PNM encoder writes (map_server cannot read
            // its default PAM), streamed a row at a time: a large map's image is never held
            // whole beside the map.
            atomic_write_with(&image_path, |out| {
                write!(out, "P5\n{} {} 255\n", map.width, map.height)?;
                let mut row = vec![0u8; map.width];
                for r in 0..map.height {
                    for (i, v) in row.iter_mut().enumerate() {
                        *v = px(map.at_image(i, r));
                    }
                    out.write_all(&row)?;
                }
                Ok(())
            })
            .map_err(|e| IoError::io(&image_path, &e))?;
        }
        MapMode::Scale => {
            let (w, h) = (map.width as u32, map.height as u32);
            let cells =
                (0..map.height).flat_map(|r| (0..map.width).map(move |i| map.at_image(i, r)));
            let px: Vec<u8> = cells
                .flat_map(|p| {
                    if p.is_nan() {
                        [UNKNOWN_GREY, 0]
                    } else {
                        [scale_grey(p), 255]
                    }
                })
                .collect();
            let mut buf = Cursor::new(Vec::new());
            image::codecs::png::PngEncoder::new(&mut buf)
                .write_image(&px, w, h, ExtendedColorType::La8)
                .map_err(|e| IoError::format(&image_path, format!("PNG encoding failed: {e}")))?;
            atomic_write(&image_path, buf.get_ref()).map_err(|e| IoError::io(&image_path, &e))?;
        }
    }

    // `{:?}` prints the shortest round-tripping decimal and always a decimal point.
    let yaml = format!(
        "image: {image_name}\nresolution: {:?}\norigin: [{:?}, {:?}, 0.0]\nnegate: 0\noccupied_thresh: {OCCUPIED_THRESH}\nfree_thresh: {FREE_THRESH}\nmode: {}\n",
        map.resolution,
        map.origin_x,
        map.origin_y,
        mode.name()
    );
    atomic_write(&yaml_path, yaml.as_bytes()).map_err(|e| IoError::io(&yaml_path, &e))
}

/// A map_server YAML's keys (ROS `map_server`, nav2): `mode` defaults to trinary.
#[derive(serde::Deserialize)]
struct MapServerYaml {
    image: String,
    resolution: f64,
    origin: Vec<f64>,
    #[serde(default)]
    negate: i64,
    occupied_thresh: f64,
    free_thresh: f64,
    #[serde(default)]
    mode: Option<String>,
}

/// Reads a map_server map (`FILE.yaml` and the image it names, relative to the YAML) into
/// occupancy probabilities as map_server interprets them: trinary and scale cells are
/// p = (255 − grey)/255 (x/255 with `negate`), trinary snapped to 1 (occupied), 0 (free) or
/// unknown by the thresholds, scale unknown where alpha < 255; raw cells are the value/100,
/// unknown above 100. The map this module writes in raw mode reads back to within 0.005.
pub fn read_map_server(yaml_path: &Path) -> Result<(OccupancyImage, MapMode), IoError> {
    let text = std::fs::read_to_string(yaml_path).map_err(|e| IoError::io(yaml_path, &e))?;
    let y: MapServerYaml = serde_yaml_ng::from_str(&text).map_err(|e| {
        let at = e
            .location()
            .map(|l| format!("line {}: ", l.line()))
            .unwrap_or_default();
        IoError::format(yaml_path, format!("{at}not a map_server YAML: {e}"))
    })?;
    let mode = match y.mode.as_deref() {
        None => MapMode::Trinary,
        Some(m) => MapMode::from_name(m).ok_or_else(|| {
            IoError::format(
                yaml_path,
                format!("mode '{m}' is not one of trinary, scale, raw"),
            )
        })?,
    };
    let [ox, oy, ..] = y.origin[..] else {
        return Err(IoError::format(
            yaml_path,
            format!(
                "origin has {} numbers, expected [x, y, yaw]",
                y.origin.len()
            ),
        ));
    };
    let image_path = yaml_path.parent().unwrap_or(Path::new(".")).join(&y.image);
    let img = image::ImageReader::open(&image_path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| IoError::io(&image_path, &e))?
        .decode()
        .map_err(|e| IoError::format(&image_path, format!("unreadable map image: {e}")))?
        .into_luma_alpha8();
    let (width, height) = (img.width() as usize, img.height() as usize);
    let mut cells = vec![f32::NAN; width * height];
    for (i, r, px) in img.enumerate_pixels() {
        let [grey, alpha] = px.0;
        let p = if y.negate != 0 {
            f64::from(grey) / 255.0
        } else {
            scale_probability(grey)
        };
        let value = match mode {
            MapMode::Trinary if p > y.occupied_thresh => 1.0,
            MapMode::Trinary if p < y.free_thresh => 0.0,
            MapMode::Trinary => f32::NAN,
            MapMode::Scale if alpha < 255 => f32::NAN,
            MapMode::Scale => p as f32,
            MapMode::Raw if grey > 100 => f32::NAN,
            MapMode::Raw => f32::from(grey) / 100.0,
        };
        cells[(height - 1 - r as usize) * width + i as usize] = value;
    }
    let map = OccupancyImage {
        width,
        height,
        resolution: y.resolution,
        origin_x: ox,
        origin_y: oy,
        cells,
    };
    map.validate(&image_path)?;
    Ok((map, mode))
}

const UNKNOWN_GREY: u8 = 128;

/// A trajectory drawn on the map preview: its legend label, its poses and its colour.
pub type MapLine<'a> = (&'a str, &'a [Pose2], [u8; 3]);

/// Writes an RGB PNG: grey level 255·(1−p) per cell (unknown mid-grey), top row = highest y,
/// and each trajectory `(label, poses, colour)` as a polyline in its colour (segments clipped
/// to the image). A map large enough for them also gets a start and an end marker on each
/// trajectory, a legend (the trajectories, the markers) and a scale bar, each in the corner
/// where it hides the least; the map's other pixels are what they would be without them.
pub fn write_map_png(
    path: &Path,
    map: &OccupancyImage,
    trajectories: &[MapLine<'_>],
) -> Result<(), IoError> {
    map.validate(path)?;
    let mut img = render_map(map, trajectories);
    draw_overlay(&mut img, map, trajectories);
    let mut buf = Cursor::new(Vec::new());
    img.write_to(&mut buf, ImageFormat::Png)
        .map_err(|e| IoError::format(path, format!("PNG encoding failed: {e}")))?;
    atomic_write(path, buf.get_ref()).map_err(|e| IoError::io(path, &e))
}

/// A trajectory's poses in continuous pixel coordinates: column from x, row from y flipped.
fn pixels(map: &OccupancyImage, poses: &[Pose2]) -> Vec<(f64, f64)> {
    poses
        .iter()
        .filter(|p| p.is_finite())
        .map(|p| {
            let c = (p.x - map.origin_x) / map.resolution;
            let r = map.height as f64 - (p.y - map.origin_y) / map.resolution;
            (c, r)
        })
        .collect()
}

/// The map's grey levels with the trajectories drawn on them (of a validated map).
fn render_map(map: &OccupancyImage, trajectories: &[MapLine<'_>]) -> RgbImage {
    let (w, h) = (map.width as u32, map.height as u32);
    let mut img = RgbImage::from_fn(w, h, |i, r| grey_pixel(map, i, r));
    for (_, poses, colour) in trajectories {
        let pts = pixels(map, poses);
        if let [only] = pts.as_slice() {
            plot_segment(&mut img, *only, *only, *colour);
        }
        for seg in pts.windows(2) {
            plot_segment(&mut img, seg[0], seg[1], *colour);
        }
    }
    img
}

/// A cell's grey on the preview: 255·(1−p), unknown mid-grey.
fn grey_pixel(map: &OccupancyImage, i: u32, r: u32) -> Rgb<u8> {
    let p = map.at_image(i as usize, r as usize);
    let g = if p.is_nan() {
        UNKNOWN_GREY
    } else {
        round_to_u8(255.0 * (1.0 - p.clamp(0.0, 1.0)))
    };
    Rgb([g, g, g])
}

/// The length of a map's scale bar, metres: the round length (1, 2 or 5 × a power of ten)
/// closest to a fifth of the map's width.
pub fn scale_bar_length(width_m: f64) -> f64 {
    let target = width_m / 5.0;
    let k = target.log10().floor() as i32;
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * 10f64.powi(k))
        .min_by(|a, b| (a / target).ln().abs().total_cmp(&(b / target).ln().abs()))
        .unwrap_or(1.0)
}

/// The scale bar's label: `5 m`, `0.2 m`, with no more decimals than the length has.
fn scale_bar_label(length: f64) -> String {
    let decimals = (-length.log10().floor()).max(0.0) as usize;
    format!("{length:.decimals$} m")
}

/// A rectangle of image pixels: left, top, width, height.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Rect {
    x: u32,
    y: u32,
    w: u32,
    h: u32,
}

#[cfg(test)]
impl Rect {
    fn contains(&self, x: u32, y: u32) -> bool {
        x >= self.x && y >= self.y && x < self.x + self.w && y < self.y + self.h
    }
}

/// Where the overlay went: the legend and scale bar boxes and the markers' squares.
#[derive(Debug, Default)]
struct Overlay {
    legend: Option<Rect>,
    scale: Option<Rect>,
    markers: Vec<Rect>,
}

const TEXT: [u8; 3] = [0, 0, 0];
const MARKER_OUTLINE: [u8; 3] = [0, 0, 0];

/// Draws `text` with its top left at (x, y), 8·`scale` pixels high (font8x8: bit 0 of a row
/// is its leftmost pixel).
fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32) {
    for (i, ch) in text.chars().enumerate() {
        let glyph = font8x8::legacy::BASIC_LEGACY
            .get(ch as usize)
            .copied()
            .unwrap_or([0; 8]);
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) != 0 {
                    let (px, py) = (x + (i as u32 * 8 + col) * scale, y + row as u32 * scale);
                    fill(
                        img,
                        Rect {
                            x: px,
                            y: py,
                            w: scale,
                            h: scale,
                        },
                        TEXT,
                    );
                }
            }
        }
    }
}

fn fill(img: &mut RgbImage, r: Rect, colour: [u8; 3]) {
    for y in r.y..(r.y + r.h).min(img.height()) {
        for x in r.x..(r.x + r.w).min(img.width()) {
            img.put_pixel(x, y, Rgb(colour));
        }
    }
}

/// A white box with a dark border.
fn panel(img: &mut RgbImage, r: Rect) {
    fill(img, r, [40, 40, 40]);
    fill(
        img,
        Rect {
            x: r.x + 1,
            y: r.y + 1,
            w: r.w - 2,
            h: r.h - 2,
        },
        [255, 255, 255],
    );
}

/// Start marker: a ring in the trajectory's colour, outlined; `size` pixels across.
fn draw_start(img: &mut RgbImage, cx: i64, cy: i64, size: u32, colour: [u8; 3]) {
    let r = f64::from(size) / 2.0;
    for dy in -(r.ceil() as i64)..=(r.ceil() as i64) {
        for dx in -(r.ceil() as i64)..=(r.ceil() as i64) {
            let d = ((dx * dx + dy * dy) as f64).sqrt();
            let (x, y) = (cx + dx, cy + dy);
            if x < 0 || y < 0 || x >= i64::from(img.width()) || y >= i64::from(img.height()) {
                continue;
            }
            if d <= r && d > r - 1.0 {
                img.put_pixel(x as u32, y as u32, Rgb(MARKER_OUTLINE));
            } else if d <= r - 1.0 && d > r * 0.45 {
                img.put_pixel(x as u32, y as u32, Rgb(colour));
            }
        }
    }
}

/// End marker: a filled square in the trajectory's colour, outlined; `size` pixels across.
fn draw_end(img: &mut RgbImage, cx: i64, cy: i64, size: u32, colour: [u8; 3]) {
    let half = i64::from(size / 2);
    for dy in -half..=half {
        for dx in -half..=half {
            let (x, y) = (cx + dx, cy + dy);
            if x < 0 || y < 0 || x >= i64::from(img.width()) || y >= i64::from(img.height()) {
                continue;
            }
            let edge = dx.abs() == half || dy.abs() == half;
            img.put_pixel(
                x as u32,
                y as u32,
                Rgb(if edge { MARKER_OUTLINE } else { colour }),
            );
        }
    }
}

/// The corners a box of `w`×`h` pixels can take, with a margin, in the order `prefer` names
/// them (0 top left, 1 top right, 2 bottom left, 3 bottom right).
fn corners(img_w: u32, img_h: u32, w: u32, h: u32, margin: u32, prefer: [usize; 4]) -> [Rect; 4] {
    let (right, bottom) = (img_w - w - margin, img_h - h - margin);
    let all = [
        (margin, margin),
        (right, margin),
        (margin, bottom),
        (right, bottom),
    ];
    prefer.map(|i| Rect {
        x: all[i].0,
        y: all[i].1,
        w,
        h,
    })
}

/// How much of the picture a box would hide: trajectory pixels (where the rendered map
/// differs from its cells' grey) weigh most, then mapped (known) cells; unknown cells cost
/// nothing.
fn hidden(img: &RgbImage, map: &OccupancyImage, r: Rect) -> u64 {
    let mut cost = 0;
    for y in r.y..r.y + r.h {
        for x in r.x..r.x + r.w {
            let g = &grey_pixel(map, x, y);
            if img.get_pixel(x, y) != g {
                cost += 1000;
            } else if g.0 != [UNKNOWN_GREY; 3] {
                cost += 1;
            }
        }
    }
    cost
}

/// Draws the markers, legend and scale bar on a rendered map, where they fit.
fn draw_overlay(img: &mut RgbImage, map: &OccupancyImage, trajectories: &[MapLine<'_>]) -> Overlay {
    let mut out = Overlay::default();
    let (w, h) = img.dimensions();
    // Text 8 px high on maps up to 1000 px, larger on larger ones.
    let s = (w.min(h) / 1000 + 1).min(4);
    let (line, gap, margin) = (10 * s, 4 * s, 4 * s);
    // Label, pixel coordinates and colour of each trajectory with a pose.
    type Drawn<'a> = (&'a str, Vec<(f64, f64)>, [u8; 3]);
    let drawn: Vec<Drawn<'_>> = trajectories
        .iter()
        .map(|(label, poses, colour)| (*label, pixels(map, poses), *colour))
        .filter(|(_, p, _)| !p.is_empty())
        .collect();
    // Legend: a line per trajectory, then the start and end markers.
    let labels: Vec<&str> = drawn.iter().map(|d| d.0).chain(["start", "end"]).collect();
    let chars = labels.iter().map(|l| l.chars().count()).max().unwrap_or(0) as u32;
    let sample = 16 * s;
    let legend_w = gap + sample + gap + 8 * s * chars + gap;
    let legend_h = gap + labels.len() as u32 * (line + gap);
    // Scale bar: its label above a bar with end ticks.
    let length = scale_bar_length(map.width as f64 * map.resolution);
    let bar = (length / map.resolution).round() as u32;
    let label = scale_bar_label(length);
    let scale_w = gap + bar.max(8 * s * label.chars().count() as u32) + gap;
    let scale_h = gap + 8 * s + gap + 4 * s + gap;
    // Overlay only where it leaves most of the map visible.
    let fits = |bw: u32, bh: u32| 2 * (bw + margin) <= w && 3 * (bh + margin) <= h;
    let with_legend = !drawn.is_empty() && fits(legend_w, legend_h);
    let with_scale = fits(scale_w, scale_h);
    if !with_legend && !with_scale {
        return out;
    }
    // Where several corners hide as little, the legend goes top right, the bar bottom left.
    // What each corner would hide is judged on the map and trajectories alone, before any
    // marker or panel is drawn: costed up front instead of on a copy of the whole image.
    let candidates = |with: bool, bw: u32, bh: u32, prefer: [usize; 4]| {
        with.then(|| corners(w, h, bw, bh, margin, prefer).map(|c| (c, hidden(img, map, c))))
    };
    let legend_corners = candidates(with_legend, legend_w, legend_h, [1, 0, 3, 2]);
    let scale_corners = candidates(with_scale, scale_w, scale_h, [2, 3, 0, 1]);
    let best = |corners: Option<[(Rect, u64); 4]>, taken: &[Rect]| {
        corners?
            .into_iter()
            .filter(|(c, _)| {
                !taken.iter().any(|t| {
                    c.x < t.x + t.w && t.x < c.x + c.w && c.y < t.y + t.h && t.y < c.y + c.h
                })
            })
            .min_by_key(|(_, cost)| *cost)
            .map(|(c, _)| c)
    };
    let marker = 6 * s + 3;
    if with_legend {
        for (_, pts, colour) in &drawn {
            let (a, b) = (pts[0], pts[pts.len() - 1]);
            for (p, start) in [(a, true), (b, false)] {
                let (cx, cy) = (p.0.floor() as i64, p.1.floor() as i64);
                if cx < 0 || cy < 0 || cx >= i64::from(w) || cy >= i64::from(h) {
                    continue;
                }
                if start {
                    draw_start(img, cx, cy, marker, *colour);
                } else {
                    draw_end(img, cx, cy, marker, *colour);
                }
                let half = i64::from(marker / 2 + 1);
                let (x0, y0) = ((cx - half).max(0) as u32, (cy - half).max(0) as u32);
                out.markers.push(Rect {
                    x: x0,
                    y: y0,
                    w: 2 * half as u32 + 1,
                    h: 2 * half as u32 + 1,
                });
            }
        }
        if let Some(r) = best(legend_corners, &[]) {
            panel(img, r);
            for (i, text) in labels.iter().enumerate() {
                let y = r.y + gap + i as u32 * (line + gap);
                let (sx, cy) = (r.x + gap, y + line / 2);
                match drawn.get(i) {
                    Some((_, _, colour)) => fill(
                        img,
                        Rect {
                            x: sx,
                            y: cy - s,
                            w: sample,
                            h: 2 * s,
                        },
                        *colour,
                    ),
                    None => {
                        let grey_marker = [90, 90, 90];
                        let c = i64::from(sx + sample / 2);
                        if *text == "start" {
                            draw_start(img, c, i64::from(cy), marker, grey_marker);
                        } else {
                            draw_end(img, c, i64::from(cy), marker, grey_marker);
                        }
                    }
                }
                draw_text(img, sx + sample + gap, y + (line - 8 * s) / 2, text, s);
            }
            out.legend = Some(r);
        }
    }
    if with_scale {
        let taken: Vec<Rect> = out.legend.into_iter().collect();
        if let Some(r) = best(scale_corners, &taken) {
            panel(img, r);
            draw_text(img, r.x + gap, r.y + gap, &label, s);
            let y = r.y + gap + 8 * s + gap;
            fill(
                img,
                Rect {
                    x: r.x + gap,
                    y,
                    w: bar,
                    h: 4 * s,
                },
                [0, 0, 0],
            );
            out.scale = Some(r);
        }
    }
    out
}

/// Clips the segment to the image (Liang–Barsky), then draws it with Bresenham, so far-away
/// poses cost nothing.
fn plot_segment(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), colour: [u8; 3]) {
    // Beyond this the segment is irrelevant to the picture and the float→int casts below
    // would saturate into an endless line.
    const FAR: f64 = 1e9;
    if [a.0, a.1, b.0, b.1]
        .iter()
        .any(|v| v.is_nan() || v.abs() >= FAR)
    {
        return;
    }
    let (w, h) = (f64::from(img.width()), f64::from(img.height()));
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    // Keep points with 0 ≤ c < w and 0 ≤ r < h (a hair inside the far edges).
    let eps = 1e-9;
    for (p, q) in [
        (-dx, a.0),
        (dx, w - eps - a.0),
        (-dy, a.1),
        (dy, h - eps - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    if t0 > t1 {
        return;
    }
    let px = |t: f64| ((a.0 + t * dx).floor() as i64, (a.1 + t * dy).floor() as i64);
    let (mut x0, mut y0) = px(t0);
    let (x1, y1) = px(t1);
    let (sx, sy) = (if x1 >= x0 { 1 } else { -1 }, if y1 >= y0 { 1 } else { -1 });
    let (ddx, ddy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let mut err = ddx + ddy;
    loop {
        if x0 >= 0 && y0 >= 0 && (x0 as u32) < img.width() && (y0 as u32) < img.height() {
            img.put_pixel(x0 as u32, y0 as u32, Rgb(colour));
        }
        if x0 == x1 && y0 == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= ddy {
            err += ddy;
            x0 += sx;
        }
        if e2 <= ddx {
            err += ddx;
            y0 += sy;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 3 wide, 2 high. Row j=0 (low y): occupied, free, unknown. Row j=1: mid, 0.65, 0.196.
    fn tiny() -> OccupancyImage {
        OccupancyImage {
            width: 3,
            height: 2,
            resolution: 0.05,
            origin_x: -1.5,
            origin_y: 2.0,
            cells: vec![0.9, 0.1, f32::NAN, 0.5, 0.65, 0.196],
        }
    }

    #[test]
    fn pgm_and_yaml_follow_map_saver() {
        let dir = tempfile::tempdir().unwrap();
        write_map_server(dir.path(), "m", &tiny()).unwrap();
        let pgm = std::fs::read(dir.path().join("m.pgm")).unwrap();
        // Any whitespace separates PGM header fields; this is what the image crate writes.
        let header = b"P5\n3 2 255\n";
        assert_eq!(
            &pgm[..header.len()],
            header,
            "{:?}",
            String::from_utf8_lossy(&pgm)
        );
        // Top image row is j=1 (highest y), then j=0.
        assert_eq!(&pgm[header.len()..], &[205, 0, 254, 0, 254, 205]);
        let yaml = std::fs::read_to_string(dir.path().join("m.yaml")).unwrap();
        assert_eq!(
            yaml,
            "image: m.pgm\nresolution: 0.05\norigin: [-1.5, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n"
        );
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 2, "temp files left: {names:?}");
    }

    /// The in-memory scale reading is the file's, bit for bit, on every grey level's
    /// neighbourhood (the map a saved state gives a localizer is the one its export gives).
    #[test]
    fn scale_in_memory_equals_scale_file_read() {
        let dir = tempfile::tempdir().unwrap();
        let cells: Vec<f32> = (0..=1020)
            .map(|k| k as f32 / 1020.0)
            .chain([f32::NAN, 0.649_9, 0.650_1, 1e-7])
            .collect();
        let map = OccupancyImage {
            width: cells.len(),
            height: 1,
            resolution: 0.05,
            origin_x: -3.25,
            origin_y: 0.125,
            cells,
        };
        write_map_server_mode(dir.path(), "m", &map, MapMode::Scale).unwrap();
        let (file, _) = read_map_server(&dir.path().join("m.yaml")).unwrap();
        let memory = as_read_from_scale(&map);
        assert_eq!(
            (memory.origin_x, memory.origin_y, memory.resolution),
            (file.origin_x, file.origin_y, file.resolution)
        );
        let bits = |m: &OccupancyImage| m.cells.iter().map(|c| c.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&memory), bits(&file));
        assert_ne!(bits(&memory), bits(&map), "scale mode quantises");
    }

    /// Every mode reads back as map_server reads it: raw keeps each probability to 0.005,
    /// scale to 1/510 with unknown cells transparent, trinary keeps the three classes.
    #[test]
    fn every_map_mode_reads_back_as_map_server_reads_it() {
        let dir = tempfile::tempdir().unwrap();
        let map = tiny();
        for mode in MapMode::ALL {
            let stem = format!("m_{}", mode.name());
            write_map_server_mode(dir.path(), &stem, &map, mode).unwrap();
            let (back, read_mode) =
                read_map_server(&dir.path().join(format!("{stem}.yaml"))).unwrap();
            assert_eq!(read_mode, mode);
            assert_eq!(
                (
                    back.width,
                    back.height,
                    back.resolution,
                    back.origin_x,
                    back.origin_y
                ),
                (3, 2, 0.05, -1.5, 2.0)
            );
            let expected: Vec<f32> = match mode {
                MapMode::Trinary => vec![1.0, 0.0, f32::NAN, f32::NAN, 1.0, 0.0],
                _ => map.cells.clone(),
            };
            let tolerance = if mode == MapMode::Raw {
                0.005
            } else {
                1.0 / 510.0
            };
            for (k, (got, want)) in back.cells.iter().zip(&expected).enumerate() {
                assert!(
                    (got.is_nan() && want.is_nan()) || (got - want).abs() <= tolerance,
                    "{mode:?} cell {k}: {got} against {want}"
                );
            }
        }
        let yaml = std::fs::read_to_string(dir.path().join("m_scale.yaml")).unwrap();
        assert!(yaml.starts_with("image: m_scale.png\n") && yaml.ends_with("mode: scale\n"));
        let raw = std::fs::read(dir.path().join("m_raw.pgm")).unwrap();
        assert!(raw.ends_with(&[50, 65, 20, 90, 10, 255]), "{raw:?}");
    }

    #[test]
    fn unreadable_map_server_files_are_one_line_errors() {
        let dir = tempfile::tempdir().unwrap();
        let yaml = dir.path().join("m.yaml");
        std::fs::write(&yaml, "image: m.pgm\nresolution: 0.05\n").unwrap();
        let e = read_map_server(&yaml).unwrap_err().to_string();
        assert!(
            e.contains("m.yaml") && e.contains("not a map_server YAML"),
            "{e}"
        );
        std::fs::write(
            &yaml,
            "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: fancy\n",
        )
        .unwrap();
        let e = read_map_server(&yaml).unwrap_err().to_string();
        assert!(e.contains("mode 'fancy'"), "{e}");
        std::fs::write(
            &yaml,
            "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        )
        .unwrap();
        std::fs::write(dir.path().join("m.pgm"), b"P5\n3 2 255\n\x00").unwrap();
        let e = read_map_server(&yaml).unwrap_err().to_string();
        assert!(e.contains("m.pgm") && !e.contains('\n'), "{e}");
    }

    #[test]
    fn bad_maps_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = tiny();
        m.cells.pop();
        let e = write_map_server(dir.path(), "m", &m)
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.pgm") && e.contains("5 cells"), "{e}");
        let mut m = tiny();
        m.resolution = 0.0;
        assert!(write_map_png(&dir.path().join("m.png"), &m, &[]).is_err());
    }

    #[test]
    fn png_has_grey_levels_and_trajectory() {
        let dir = tempfile::tempdir().unwrap();
        let map = OccupancyImage {
            width: 10,
            height: 10,
            resolution: 1.0,
            origin_x: 0.0,
            origin_y: 0.0,
            cells: (0..100)
                .map(|k| if k == 0 { f32::NAN } else { 0.25 })
                .collect(),
        };
        // From cell (1,1) to cell (8,1) along y = 1.5, plus a segment far outside.
        let traj = [
            Pose2::new(1.5, 1.5, 0.0),
            Pose2::new(8.5, 1.5, 0.0),
            Pose2::new(1e9, -1e9, 0.0),
        ];
        let p = dir.path().join("m.png");
        write_map_png(&p, &map, &[("trajectory", &traj, [255, 0, 0])]).unwrap();
        let img = image::open(&p).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (10, 10));
        // Cell (0,0) is at the bottom-left: image row 9.
        assert_eq!(img.get_pixel(0, 9).0, [UNKNOWN_GREY; 3]);
        assert_eq!(img.get_pixel(5, 5).0, [191; 3]);
        for i in 1..=8 {
            assert_eq!(img.get_pixel(i, 8).0, [255, 0, 0], "column {i}");
        }
        assert_eq!(img.get_pixel(1, 7).0, [191; 3]);
        // Too small for a legend or a scale bar: the picture is the map and the line alone.
        assert_eq!(img, render_map(&map, &[("trajectory", &traj, [255, 0, 0])]));
    }

    #[test]
    fn the_scale_bar_is_a_round_fifth_of_the_map() {
        for (width, length, label) in [
            (5.0, 1.0, "1 m"),
            (10.0, 2.0, "2 m"),
            (20.0, 5.0, "5 m"),
            (30.0, 5.0, "5 m"),
            (50.0, 10.0, "10 m"),
            (100.0, 20.0, "20 m"),
            (1.0, 0.2, "0.2 m"),
        ] {
            let l = scale_bar_length(width);
            assert!((l - length).abs() < 1e-9, "{width} m wide: {l} m");
            assert_eq!(scale_bar_label(l), label);
        }
    }

    /// A 20 m × 15 m map (5 cm cells), all known and free, with `traj` on it.
    fn room() -> OccupancyImage {
        OccupancyImage {
            width: 400,
            height: 300,
            resolution: 0.05,
            origin_x: 0.0,
            origin_y: 0.0,
            cells: vec![0.25; 400 * 300],
        }
    }

    #[test]
    fn the_map_preview_has_a_scale_bar_and_a_legend_over_nothing_else() {
        let map = room();
        let traj = [Pose2::new(6.0, 6.0, 0.0), Pose2::new(14.0, 8.0, 0.0)];
        let gt = [Pose2::new(6.0, 6.2, 0.0), Pose2::new(14.0, 8.2, 0.0)];
        let lines: [MapLine<'_>; 2] = [
            ("ground truth", &gt, [0, 160, 0]),
            ("trajectory", &traj, [220, 30, 30]),
        ];
        let plain = render_map(&map, &lines);
        let mut img = plain.clone();
        let overlay = draw_overlay(&mut img, &map, &lines);
        let legend = overlay.legend.expect("a legend");
        let scale = overlay.scale.expect("a scale bar");
        // Nothing to avoid: the legend at the top right, the scale bar at the bottom left.
        assert!(legend.x > 200 && legend.y < 20, "{legend:?}");
        assert!(scale.x < 20 && scale.y > 200, "{scale:?}");
        // Four markers (start and end of two lines); every other pixel is the map's.
        assert_eq!(overlay.markers.len(), 4);
        let mut changed = [0usize; 2];
        for (x, y, p) in img.enumerate_pixels() {
            if p == plain.get_pixel(x, y) {
                continue;
            }
            if legend.contains(x, y) {
                changed[0] += 1;
            } else if scale.contains(x, y) {
                changed[1] += 1;
            } else {
                assert!(
                    overlay.markers.iter().any(|m| m.contains(x, y)),
                    "pixel ({x}, {y}) changed outside the overlay"
                );
            }
        }
        assert!(changed[0] > 100 && changed[1] > 100, "{changed:?}");
        // The bar: 5 m of 5 cm cells, black.
        let bar_row = (scale.y..scale.y + scale.h)
            .map(|y| {
                (scale.x..scale.x + scale.w)
                    .filter(|&x| img.get_pixel(x, y).0 == [0, 0, 0])
                    .count()
            })
            .max()
            .unwrap();
        assert_eq!(bar_row, 100);
        // The legend shows each line's colour.
        for c in [[0, 160, 0], [220, 30, 30]] {
            assert!(
                img.enumerate_pixels()
                    .any(|(x, y, p)| legend.contains(x, y) && p.0 == c),
                "{c:?} not in the legend"
            );
        }
        // Written as a valid PNG of the map's size.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.png");
        write_map_png(&p, &map, &lines).unwrap();
        assert_eq!(image::open(&p).unwrap().to_rgb8(), img);
    }

    #[test]
    fn the_legend_avoids_the_trajectory() {
        let map = room();
        // Through the top right corner.
        let traj = [Pose2::new(10.0, 7.0, 0.0), Pose2::new(19.9, 14.9, 0.0)];
        let lines: [MapLine<'_>; 1] = [("trajectory", &traj, [220, 30, 30])];
        let mut img = render_map(&map, &lines);
        let overlay = draw_overlay(&mut img, &map, &lines);
        let legend = overlay.legend.unwrap();
        assert!(legend.x < 20 && legend.y < 20, "top left: {legend:?}");
        assert!(overlay.scale.unwrap().y > 200);
    }
}
