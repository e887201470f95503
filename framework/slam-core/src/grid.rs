//! Tiled, layered grids and the zero-copy views through which stages read and write them.
//!
//! A grid is a sparse table of 32×32-cell tiles. Each cell holds `layers` f32 values, stored
//! cell-major (a cell's layers are contiguous). Layer 0 is always the occupancy probability
//! in [0, 1]; other layers belong to the cell model (hits, visits, mean hit point, ...).
//!
//! Tiles are reference-counted and copied on write, so particle maps share what they have not
//! changed. Views carry raw tile pointers: a matcher reads any cell with two loads and no call,
//! whether the grid lives in the host or in a plugin library.

use std::sync::Arc;

use abi_stable::{StableAbi, std_types::RSlice};

use crate::rounding::floor_to_i32;
use crate::{Pose2, ScanView};

/// log2 of the tile side in cells.
pub const TILE_SHIFT: u32 = 5;
/// Tile side in cells (GMapping's patch size).
pub const TILE_SIDE: i32 = 1 << TILE_SHIFT;
/// Cells per tile.
pub const TILE_CELLS: usize = (TILE_SIDE * TILE_SIDE) as usize;
const TILE_MASK: i32 = TILE_SIDE - 1;

/// Largest side of a grid's tile table, in tiles: a grid never spans more than 512 × 512
/// tiles (16384 × 16384 cells; 819 m at 5 cm). Its table then takes at most 6 MiB of
/// pointers and its raster 1 GiB; a tile that would widen it further is refused (not
/// writable) and counted ([`TiledGrid::refused_tiles`]), never allocated.
pub const MAX_TABLE_TILES: i32 = 512;
/// Tiles farther than this from the origin (in tiles, either axis) are never covered, and
/// segments are clipped to this square before they are traced: cell indices stay 64 times
/// below `i32` overflow (2^25 cells: 1678 km at 5 cm), and a ray to a far or non-finite
/// point costs at most what the square holds.
pub const MAX_TILE_COORD: i32 = 1 << 20;

/// Tile coordinates: tile (tx, ty) holds cells tx·32 ≤ ix < (tx+1)·32 (and likewise y).
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TileKey {
    pub tx: i32,
    pub ty: i32,
}

/// Where the tile table sits. Cell (ix, iy) covers world x ∈ [ix·res, (ix+1)·res).
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub struct GridGeometry {
    pub resolution: f64,
    pub tile_x0: i32,
    pub tile_y0: i32,
    pub tiles_w: u32,
    pub tiles_h: u32,
}

/// Bound of [`floor_to_cell`]'s result, cells: 32 times [`MAX_TILE_COORD`]'s cells, so a cell
/// at or beyond it lies outside every grid's table, as a saturated `i32` does.
pub const FAR_CELL: i32 = 1 << 30;
const _: () = assert!((MAX_TILE_COORD as i64 + 1) * (TILE_SIDE as i64) < FAR_CELL as i64);

/// The cell index of a coordinate in cells, for lookups: `v.floor() as i32` where that is
/// within ±[`FAR_CELL`], else ±`FAR_CELL` (NaN: −`FAR_CELL`). A cell that far is outside
/// every grid's table and reads the layer default, as the saturated `floor() as i32` does,
/// so a lookup through either reads the same value (except for NaN, which `floor() as i32`
/// takes to cell 0). Unlike [`floor_to_i32`] it needs no saturation, so a loop of it
/// vectorises (the truncation is one `cvttpd2dq`).
#[inline(always)]
pub fn floor_to_cell(v: f64) -> i32 {
    let far = FAR_CELL as f64;
    // `max` before `min`: a NaN becomes −far.
    let v = v.max(-far).min(far);
    // SAFETY: `v` is within ±2^30, not NaN, so its truncation is an `i32`.
    let t = unsafe { v.to_int_unchecked::<i32>() };
    t - i32::from((t as f64) > v)
}

impl GridGeometry {
    #[inline]
    pub fn world_to_cell(&self, x: f64, y: f64) -> (i32, i32) {
        (
            floor_to_i32(x / self.resolution),
            floor_to_i32(y / self.resolution),
        )
    }

    /// Centre of a cell in world coordinates.
    #[inline]
    pub fn cell_center(&self, ix: i32, iy: i32) -> (f64, f64) {
        (
            (ix as f64 + 0.5) * self.resolution,
            (iy as f64 + 0.5) * self.resolution,
        )
    }

    /// Index into the tile table, if the tile is inside it.
    #[inline]
    fn tile_slot(&self, ix: i32, iy: i32) -> Option<usize> {
        let tx = (ix >> TILE_SHIFT) - self.tile_x0;
        let ty = (iy >> TILE_SHIFT) - self.tile_y0;
        if tx < 0 || ty < 0 || tx as u32 >= self.tiles_w || ty as u32 >= self.tiles_h {
            None
        } else {
            Some(ty as usize * self.tiles_w as usize + tx as usize)
        }
    }

    /// Cell bounds of the table: (min_ix, min_iy, max_ix exclusive, max_iy exclusive).
    pub fn cell_bounds(&self) -> (i32, i32, i32, i32) {
        (
            self.tile_x0 * TILE_SIDE,
            self.tile_y0 * TILE_SIDE,
            (self.tile_x0 + self.tiles_w as i32) * TILE_SIDE,
            (self.tile_y0 + self.tiles_h as i32) * TILE_SIDE,
        )
    }
}

#[inline]
fn in_tile(ix: i32, iy: i32) -> usize {
    ((iy & TILE_MASK) * TILE_SIDE + (ix & TILE_MASK)) as usize
}

/// Why [`GridView::new`] or [`GridViewMut::new`] refused the parts it was given.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GridViewError(pub String);

impl std::fmt::Display for GridViewError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for GridViewError {}

/// Checks what a view's reads rely on besides its tile pointers: at least one layer, one
/// default per layer, one table slot per tile of the geometry, a usable resolution, and
/// cell bounds that fit `i32`.
fn check_parts(
    geometry: &GridGeometry,
    layers: usize,
    defaults: usize,
    slots: usize,
) -> Result<(), GridViewError> {
    let bad = |m: String| Err(GridViewError(m));
    if layers == 0 || layers > u32::MAX as usize / TILE_CELLS {
        return bad(format!(
            "a grid view needs at least one layer (the occupancy) and at most {}; got {layers}",
            u32::MAX as usize / TILE_CELLS
        ));
    }
    if defaults != layers {
        return bad(format!(
            "a {layers}-layer grid view needs one default per layer; got {defaults}"
        ));
    }
    let want = (geometry.tiles_w as usize).checked_mul(geometry.tiles_h as usize);
    if want != Some(slots) {
        return bad(format!(
            "a table of {} × {} tiles has {} slots; got {slots}",
            geometry.tiles_w,
            geometry.tiles_h,
            geometry.tiles_w as u64 * geometry.tiles_h as u64
        ));
    }
    if !(geometry.resolution.is_finite() && geometry.resolution > 0.0) {
        return bad(format!(
            "a grid's resolution must be a positive number of metres per cell; got {}",
            geometry.resolution
        ));
    }
    let side = TILE_SIDE as i64;
    let x = (
        geometry.tile_x0 as i64,
        geometry.tile_x0 as i64 + geometry.tiles_w as i64,
    );
    let y = (
        geometry.tile_y0 as i64,
        geometry.tile_y0 as i64 + geometry.tiles_h as i64,
    );
    let fits = |(lo, hi): (i64, i64)| lo * side >= i32::MIN as i64 && hi * side <= i32::MAX as i64;
    if !(fits(x) && fits(y)) {
        return bad(format!(
            "a table of tiles from ({}, {}) spanning {} × {} has cell indices beyond i32",
            geometry.tile_x0, geometry.tile_y0, geometry.tiles_w, geometry.tiles_h
        ));
    }
    Ok(())
}

/// A panic for a layer a view does not have; out of line, so reads stay two loads.
#[cold]
#[inline(never)]
fn no_such_layer(layer: u32, layers: u32) -> ! {
    panic!("layer {layer} of a {layers}-layer grid view")
}

/// A read-only pointer to a tile's cells (`layers · TILE_CELLS` values of the view it sits
/// in), or null for a tile that was never written: its cells read as the layer defaults.
///
/// The field is private, so safe code cannot make one: [`TiledGrid`] and the constructors of
/// [`GridView`] do, and an unsafe caller can with [`TilePtr::from_raw`] under its stated
/// conditions. That is what lets [`GridView::get`] read a cell with no length check.
///
/// ```compile_fail,E0603
/// // Outside slam-core a tile pointer cannot be made from any pointer:
/// let p = slam_core::grid::TilePtr(std::ptr::null());
/// ```
#[repr(transparent)]
#[derive(StableAbi, Clone, Copy, Debug)]
pub struct TilePtr(*const f32);

impl TilePtr {
    /// A tile that was never written.
    pub const NULL: TilePtr = TilePtr(std::ptr::null());

    /// # Safety
    /// `ptr` is null, or points to `layers · TILE_CELLS` initialised `f32` values that nothing
    /// writes while any view holding this pointer lives, for the `layers` of every view it is
    /// put in (see [`GridView::from_raw_parts`]).
    pub const unsafe fn from_raw(ptr: *const f32) -> TilePtr {
        TilePtr(ptr)
    }

    #[inline]
    pub fn is_null(self) -> bool {
        self.0.is_null()
    }

    #[inline]
    pub fn as_ptr(self) -> *const f32 {
        self.0
    }
}

/// A writable pointer to a tile, or null for a tile this view may not write. Like
/// [`TilePtr`], only the grid code and unsafe callers ([`TilePtrMut::from_raw`]) make one.
///
/// ```compile_fail,E0603
/// let p = slam_core::grid::TilePtrMut(std::ptr::null_mut());
/// ```
#[repr(transparent)]
#[derive(StableAbi, Clone, Copy, Debug)]
pub struct TilePtrMut(*mut f32);

impl TilePtrMut {
    /// A tile the view may not write.
    pub const NULL: TilePtrMut = TilePtrMut(std::ptr::null_mut());

    /// # Safety
    /// `ptr` is null, or points to `layers · TILE_CELLS` initialised `f32` values that only
    /// the one view holding this pointer reads or writes while it lives, for the `layers` of
    /// that view (see [`GridViewMut::from_raw_parts`]).
    pub const unsafe fn from_raw(ptr: *mut f32) -> TilePtrMut {
        TilePtrMut(ptr)
    }

    #[inline]
    pub fn is_null(self) -> bool {
        self.0.is_null()
    }

    #[inline]
    pub fn as_ptr(self) -> *mut f32 {
        self.0
    }
}

/// A read-only view of a grid, valid while the grid is borrowed.
///
/// Its fields are private: a view comes from [`TiledGrid::view`], from the checked
/// [`GridView::new`], or from the unsafe [`GridView::from_raw_parts`], so every view's
/// tile pointers hold what its `get` reads.
///
/// ```compile_fail,E0451
/// use abi_stable::std_types::RSlice;
/// use slam_core::grid::{GridGeometry, GridView};
/// let geometry = GridGeometry { resolution: 0.05, tile_x0: 0, tile_y0: 0, tiles_w: 0, tiles_h: 0 };
/// // Private fields: a view cannot be put together from arbitrary parts.
/// let v = GridView { geometry, layers: 3, defaults: RSlice::from_slice(&[0.5]), tiles: RSlice::from_slice(&[]) };
/// ```
///
/// The checked constructor refuses parts that do not fit together:
///
/// ```
/// use slam_core::grid::{GridGeometry, GridView, TILE_CELLS};
/// let geometry = GridGeometry { resolution: 0.05, tile_x0: 0, tile_y0: 0, tiles_w: 1, tiles_h: 1 };
/// let cells = vec![0.25f32; TILE_CELLS];
/// let mut table = Vec::new();
/// let v = GridView::new(geometry, &[0.5], &[Some(&cells[..])], &mut table).unwrap();
/// assert_eq!(v.get(0, 3, 4), 0.25);
/// let mut table = Vec::new();
/// assert!(GridView::new(geometry, &[0.5, 0.0], &[Some(&cells[..])], &mut table).is_err());
/// ```
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug)]
pub struct GridView<'a> {
    geometry: GridGeometry,
    layers: u32,
    /// One value per layer: what cells of never-written tiles hold.
    defaults: RSlice<'a, f32>,
    tiles: RSlice<'a, TilePtr>,
}

// SAFETY: a view only reads memory that its borrow keeps alive and unchanged.
unsafe impl Send for GridView<'_> {}
unsafe impl Sync for GridView<'_> {}

impl<'a> GridView<'a> {
    /// A view of tiles the caller holds: `tiles[slot]` is the tile at
    /// `(tile_x0 + slot % tiles_w, tile_y0 + slot / tiles_w)`, `None` for one never written,
    /// each `defaults.len() · TILE_CELLS` values, cell-major (a cell's layers are
    /// contiguous). `table` receives the tile pointers the view reads through. Refuses
    /// parts that do not fit together (a wrong tile count or length, no layer, a resolution
    /// that is not a positive number).
    pub fn new(
        geometry: GridGeometry,
        defaults: &'a [f32],
        tiles: &[Option<&'a [f32]>],
        table: &'a mut Vec<TilePtr>,
    ) -> Result<GridView<'a>, GridViewError> {
        let layers = defaults.len();
        check_parts(&geometry, layers, defaults.len(), tiles.len())?;
        if let Some((slot, t)) = tiles
            .iter()
            .enumerate()
            .find_map(|(s, t)| t.filter(|t| t.len() != layers * TILE_CELLS).map(|t| (s, t)))
        {
            return Err(GridViewError(format!(
                "tile {slot} holds {} values; a {layers}-layer view needs {} per tile",
                t.len(),
                layers * TILE_CELLS
            )));
        }
        table.clear();
        table.extend(
            tiles
                .iter()
                .map(|t| t.map_or(TilePtr::NULL, |t| TilePtr(t.as_ptr()))),
        );
        let table: &'a [TilePtr] = table;
        Ok(GridView {
            geometry,
            layers: layers as u32,
            defaults: RSlice::from_slice(defaults),
            tiles: RSlice::from_slice(table),
        })
    }

    /// A view over a tile-pointer table kept by the caller (as [`TiledGrid`] keeps its own),
    /// with the checks of [`GridView::new`] on everything but the pointers.
    ///
    /// # Safety
    /// Every non-null pointer of `tiles` points to `layers · TILE_CELLS` initialised `f32`
    /// values that nothing writes for `'a`.
    pub unsafe fn from_raw_parts(
        geometry: GridGeometry,
        layers: u32,
        defaults: &'a [f32],
        tiles: &'a [TilePtr],
    ) -> Result<GridView<'a>, GridViewError> {
        check_parts(&geometry, layers as usize, defaults.len(), tiles.len())?;
        Ok(GridView {
            geometry,
            layers,
            defaults: RSlice::from_slice(defaults),
            tiles: RSlice::from_slice(tiles),
        })
    }

    #[inline]
    pub fn geometry(&self) -> GridGeometry {
        self.geometry
    }

    /// Values per cell (at least 1: the occupancy).
    #[inline]
    pub fn layers(&self) -> u32 {
        self.layers
    }

    /// One value per layer: what cells of never-written tiles hold.
    #[inline]
    pub fn defaults(&self) -> &'a [f32] {
        self.defaults.as_slice()
    }

    /// The tile table, row-major from (`tile_x0`, `tile_y0`).
    #[inline]
    pub fn tiles(&self) -> &'a [TilePtr] {
        self.tiles.as_slice()
    }

    /// The cells of the tile at `key` (`layers · TILE_CELLS` values, cell-major; cell
    /// (ix, iy) of the tile at `((iy mod 32) · 32 + ix mod 32) · layers`), or None where the
    /// tile was never written or lies outside the table.
    #[inline]
    pub fn tile(&self, key: TileKey) -> Option<&'a [f32]> {
        let g = &self.geometry;
        let (tx, ty) = (
            key.tx as i64 - g.tile_x0 as i64,
            key.ty as i64 - g.tile_y0 as i64,
        );
        if tx < 0 || ty < 0 || tx >= g.tiles_w as i64 || ty >= g.tiles_h as i64 {
            return None;
        }
        self.slot_cells(ty as usize * g.tiles_w as usize + tx as usize)
    }

    /// The written tiles with their keys, in table order.
    pub fn written_tiles(&self) -> impl Iterator<Item = (TileKey, &'a [f32])> + 'a {
        let (g, view) = (self.geometry, *self);
        (0..self.tiles.len()).filter_map(move |slot| {
            let cells = view.slot_cells(slot)?;
            let key = TileKey {
                tx: g.tile_x0 + (slot % g.tiles_w as usize) as i32,
                ty: g.tile_y0 + (slot / g.tiles_w as usize) as i32,
            };
            Some((key, cells))
        })
    }

    #[inline]
    fn slot_cells(&self, slot: usize) -> Option<&'a [f32]> {
        let p = self.tiles.as_slice()[slot].0;
        // SAFETY: a non-null tile of a view holds layers·TILE_CELLS values for 'a (the
        // view's constructors and `TilePtr::from_raw` require it).
        (!p.is_null())
            .then(|| unsafe { std::slice::from_raw_parts(p, self.layers as usize * TILE_CELLS) })
    }

    #[inline]
    pub fn resolution(&self) -> f64 {
        self.geometry.resolution
    }

    #[inline]
    pub fn world_to_cell(&self, x: f64, y: f64) -> (i32, i32) {
        self.geometry.world_to_cell(x, y)
    }

    /// Value of `layer` at cell (ix, iy); the layer default outside written tiles. Panics
    /// for a layer the view does not have.
    #[inline]
    pub fn get(&self, layer: u32, ix: i32, iy: i32) -> f32 {
        if layer >= self.layers {
            no_such_layer(layer, self.layers);
        }
        if let Some(slot) = self.geometry.tile_slot(ix, iy) {
            let p = self.tiles.as_slice()[slot].0;
            if !p.is_null() {
                // SAFETY: a non-null tile holds layers·TILE_CELLS values, and
                // layer < layers.
                return unsafe { *p.add(in_tile(ix, iy) * self.layers as usize + layer as usize) };
            }
        }
        self.defaults.as_slice()[layer as usize]
    }

    /// All layers of a cell, or None where the tile was never written.
    #[inline]
    pub fn cell(&self, ix: i32, iy: i32) -> Option<&'a [f32]> {
        let slot = self.geometry.tile_slot(ix, iy)?;
        let p = self.tiles.as_slice()[slot].0;
        if p.is_null() {
            return None;
        }
        let n = self.layers as usize;
        // SAFETY: as in `get`.
        Some(unsafe { std::slice::from_raw_parts(p.add(in_tile(ix, iy) * n), n) })
    }

    /// Occupancy probability at cell (ix, iy).
    #[inline]
    pub fn occupancy(&self, ix: i32, iy: i32) -> f32 {
        self.get(0, ix, iy)
    }

    /// Occupancy at a world point, bilinearly interpolated between cell centres.
    pub fn occupancy_bilinear(&self, x: f64, y: f64) -> f64 {
        let r = self.geometry.resolution;
        let gx = x / r - 0.5;
        let gy = y / r - 0.5;
        let ix = gx.floor();
        let iy = gy.floor();
        let fx = gx - ix;
        let fy = gy - iy;
        let (ix, iy) = (ix as i32, iy as i32);
        let v00 = self.occupancy(ix, iy) as f64;
        let v10 = self.occupancy(ix + 1, iy) as f64;
        let v01 = self.occupancy(ix, iy + 1) as f64;
        let v11 = self.occupancy(ix + 1, iy + 1) as f64;
        (v00 * (1.0 - fx) + v10 * fx) * (1.0 - fy) + (v01 * (1.0 - fx) + v11 * fx) * fy
    }

    /// Whether any tile was ever written.
    pub fn is_empty(&self) -> bool {
        self.tiles.as_slice().iter().all(|t| t.0.is_null())
    }

    /// Cell bounds of written tiles: (min_ix, min_iy, max_ix exclusive, max_iy exclusive).
    pub fn written_bounds(&self) -> Option<(i32, i32, i32, i32)> {
        let g = &self.geometry;
        let mut b: Option<(i32, i32, i32, i32)> = None;
        for (slot, t) in self.tiles.as_slice().iter().enumerate() {
            if t.0.is_null() {
                continue;
            }
            let tx = g.tile_x0 + (slot % g.tiles_w as usize) as i32;
            let ty = g.tile_y0 + (slot / g.tiles_w as usize) as i32;
            let (x0, y0) = (tx * TILE_SIDE, ty * TILE_SIDE);
            b = Some(match b {
                None => (x0, y0, x0 + TILE_SIDE, y0 + TILE_SIDE),
                Some((a, b2, c, d)) => (
                    a.min(x0),
                    b2.min(y0),
                    c.max(x0 + TILE_SIDE),
                    d.max(y0 + TILE_SIDE),
                ),
            });
        }
        b
    }
}

/// A writable view of the tiles a scan may touch. Other tiles are not writable through it
/// (they may be shared with other hypotheses). Its fields are private, as [`GridView`]'s:
/// it comes from [`TiledGrid::view_mut`], [`GridViewMut::new`] or the unsafe
/// [`GridViewMut::from_raw_parts`].
///
/// ```compile_fail,E0451
/// use abi_stable::std_types::RSlice;
/// use slam_core::grid::{GridGeometry, GridViewMut};
/// let geometry = GridGeometry { resolution: 0.05, tile_x0: 0, tile_y0: 0, tiles_w: 0, tiles_h: 0 };
/// let v = GridViewMut { geometry, layers: 3, defaults: RSlice::from_slice(&[0.5]), tiles: RSlice::from_slice(&[]) };
/// ```
#[repr(C)]
#[derive(StableAbi, Debug)]
pub struct GridViewMut<'a> {
    geometry: GridGeometry,
    layers: u32,
    defaults: RSlice<'a, f32>,
    tiles: RSlice<'a, TilePtrMut>,
}

// SAFETY: the view is the only writer of its tiles while it lives (see `TiledGrid::view_mut`).
unsafe impl Send for GridViewMut<'_> {}

impl<'a> GridViewMut<'a> {
    /// A writable view of tiles the caller holds, laid out as for [`GridView::new`]; `None`
    /// for a tile the view may not write. `table` receives the tile pointers. Refuses parts
    /// that do not fit together.
    pub fn new(
        geometry: GridGeometry,
        defaults: &'a [f32],
        tiles: Vec<Option<&'a mut [f32]>>,
        table: &'a mut Vec<TilePtrMut>,
    ) -> Result<GridViewMut<'a>, GridViewError> {
        let layers = defaults.len();
        check_parts(&geometry, layers, defaults.len(), tiles.len())?;
        if let Some((slot, n)) = tiles.iter().enumerate().find_map(|(s, t)| {
            t.as_ref()
                .filter(|t| t.len() != layers * TILE_CELLS)
                .map(|t| (s, t.len()))
        }) {
            return Err(GridViewError(format!(
                "tile {slot} holds {n} values; a {layers}-layer view needs {} per tile",
                layers * TILE_CELLS
            )));
        }
        table.clear();
        table.extend(
            tiles
                .into_iter()
                .map(|t| t.map_or(TilePtrMut::NULL, |t| TilePtrMut(t.as_mut_ptr()))),
        );
        let table: &'a [TilePtrMut] = table;
        Ok(GridViewMut {
            geometry,
            layers: layers as u32,
            defaults: RSlice::from_slice(defaults),
            tiles: RSlice::from_slice(table),
        })
    }

    /// A writable view over a tile-pointer table kept by the caller, with the checks of
    /// [`GridViewMut::new`] on everything but the pointers.
    ///
    /// # Safety
    /// Every non-null pointer of `tiles` points to `layers · TILE_CELLS` initialised `f32`
    /// values that nothing else reads or writes for `'a`, and no two are the same.
    pub unsafe fn from_raw_parts(
        geometry: GridGeometry,
        layers: u32,
        defaults: &'a [f32],
        tiles: &'a [TilePtrMut],
    ) -> Result<GridViewMut<'a>, GridViewError> {
        check_parts(&geometry, layers as usize, defaults.len(), tiles.len())?;
        Ok(GridViewMut {
            geometry,
            layers,
            defaults: RSlice::from_slice(defaults),
            tiles: RSlice::from_slice(tiles),
        })
    }

    #[inline]
    pub fn geometry(&self) -> GridGeometry {
        self.geometry
    }

    /// Values per cell (at least 1: the occupancy).
    #[inline]
    pub fn layers(&self) -> u32 {
        self.layers
    }

    /// One value per layer: what cells of never-written tiles hold.
    #[inline]
    pub fn defaults(&self) -> &'a [f32] {
        self.defaults.as_slice()
    }

    #[inline]
    pub fn resolution(&self) -> f64 {
        self.geometry.resolution
    }

    #[inline]
    pub fn world_to_cell(&self, x: f64, y: f64) -> (i32, i32) {
        self.geometry.world_to_cell(x, y)
    }

    /// The layers of a cell, or None if the cell is outside the writable footprint.
    #[inline]
    pub fn cell_mut(&mut self, ix: i32, iy: i32) -> Option<&mut [f32]> {
        let slot = self.geometry.tile_slot(ix, iy)?;
        let p = self.tiles.as_slice()[slot].0;
        if p.is_null() {
            return None;
        }
        let n = self.layers as usize;
        // SAFETY: the tile is uniquely owned by this view and holds layers·TILE_CELLS values.
        Some(unsafe { std::slice::from_raw_parts_mut(p.add(in_tile(ix, iy) * n), n) })
    }

    /// The cells of the tile at `key` for writing, laid out as [`GridView::tile`] says
    /// (`layers · TILE_CELLS` values, cell-major), or null where the view may not write it.
    /// A raw pointer rather than a slice, so that a cell model walking a ray can hold the
    /// cells of several tiles at once (and prefetch them) with one bounds test per tile
    /// instead of one per cell; writing through it is sound while this view is borrowed
    /// mutably and not used otherwise.
    #[inline]
    pub fn tile_ptr_mut(&mut self, key: TileKey) -> *mut f32 {
        let g = &self.geometry;
        let (tx, ty) = (
            key.tx as i64 - g.tile_x0 as i64,
            key.ty as i64 - g.tile_y0 as i64,
        );
        if tx < 0 || ty < 0 || tx >= g.tiles_w as i64 || ty >= g.tiles_h as i64 {
            return std::ptr::null_mut();
        }
        self.tiles.as_slice()[ty as usize * g.tiles_w as usize + tx as usize].0
    }

    /// Reads a cell (writable or not, tiles outside the footprint read as defaults). Panics
    /// for a layer the view does not have.
    #[inline]
    pub fn get(&self, layer: u32, ix: i32, iy: i32) -> f32 {
        if layer >= self.layers {
            no_such_layer(layer, self.layers);
        }
        if let Some(slot) = self.geometry.tile_slot(ix, iy) {
            let p = self.tiles.as_slice()[slot].0;
            if !p.is_null() {
                // SAFETY: as in `cell_mut`, and layer < layers.
                return unsafe { *p.add(in_tile(ix, iy) * self.layers as usize + layer as usize) };
            }
        }
        self.defaults.as_slice()[layer as usize]
    }
}

/// One tile's storage.
#[derive(Clone, Debug, PartialEq)]
struct Tile(Box<[f32]>);

/// An owned, growable, copy-on-write tiled grid. Map stores own these; stages only see views.
#[derive(Debug)]
pub struct TiledGrid {
    geometry: GridGeometry,
    layers: usize,
    defaults: Vec<f32>,
    tiles: Vec<Option<Arc<Tile>>>,
    ptrs: Vec<TilePtr>,
    /// The last [`TiledGrid::view_mut`]'s table: null but for the slots in `scratch_set`, for
    /// the table laid out as `scratch_geometry`. Only those slots are nulled for the next
    /// view, not the whole table (a few hundred KiB per insertion on a large map).
    scratch_mut: Vec<TilePtrMut>,
    scratch_set: Vec<usize>,
    scratch_geometry: Option<GridGeometry>,
    /// Tile requests refused because they lay outside the bounds (see [`MAX_TABLE_TILES`]).
    refused: u64,
}

// SAFETY: the pointer tables only cache addresses of tiles the grid owns (through `Arc`s);
// `&TiledGrid` only reads, and every write goes through `&mut self` and copies shared tiles
// first (`Arc::make_mut`), so no tile is written while another grid can read it.
unsafe impl Send for TiledGrid {}
unsafe impl Sync for TiledGrid {}

impl Clone for TiledGrid {
    /// Shares every tile: the copy costs one pointer per tile, and a tile is duplicated only
    /// when one of the two grids writes to it.
    fn clone(&self) -> Self {
        TiledGrid {
            geometry: self.geometry,
            layers: self.layers,
            defaults: self.defaults.clone(),
            tiles: self.tiles.clone(),
            ptrs: self.ptrs.clone(),
            scratch_mut: Vec::new(),
            scratch_set: Vec::new(),
            scratch_geometry: None,
            refused: self.refused,
        }
    }
}

impl TiledGrid {
    pub fn new(resolution: f64, defaults: Vec<f32>) -> Self {
        assert!(
            !defaults.is_empty(),
            "a grid needs at least the occupancy layer"
        );
        TiledGrid {
            geometry: GridGeometry {
                resolution,
                tile_x0: 0,
                tile_y0: 0,
                tiles_w: 0,
                tiles_h: 0,
            },
            layers: defaults.len(),
            defaults,
            tiles: Vec::new(),
            ptrs: Vec::new(),
            scratch_mut: Vec::new(),
            scratch_set: Vec::new(),
            scratch_geometry: None,
            refused: 0,
        }
    }

    pub fn geometry(&self) -> GridGeometry {
        self.geometry
    }

    pub fn layers(&self) -> usize {
        self.layers
    }

    pub fn defaults(&self) -> &[f32] {
        &self.defaults
    }

    /// Tile requests of [`view_mut`](Self::view_mut) refused so far because the tile lay
    /// outside [`MAX_TILE_COORD`] or would have widened the table beyond
    /// [`MAX_TABLE_TILES`]: those tiles were not writable.
    pub fn refused_tiles(&self) -> u64 {
        self.refused
    }

    /// Tiles that hold data.
    pub fn allocated_tiles(&self) -> usize {
        self.tiles.iter().filter(|t| t.is_some()).count()
    }

    /// Tiles whose storage is also held by another grid (copy-on-write sharing).
    pub fn shared_tiles(&self) -> usize {
        self.tiles
            .iter()
            .flatten()
            .filter(|t| Arc::strong_count(t) > 1)
            .count()
    }

    /// Whether two grids hold the very same storage for a tile.
    pub fn shares_tile_with(&self, other: &TiledGrid, key: TileKey) -> bool {
        match (self.tile(key), other.tile(key)) {
            (Some(a), Some(b)) => Arc::ptr_eq(a, b),
            _ => false,
        }
    }

    /// Whether the two grids are one map: the same table, layers and refusals, and every tile
    /// the same shared tile (as right after a clone). Writing the same input into both then
    /// gives the same map.
    pub fn shares_every_tile_with(&self, other: &TiledGrid) -> bool {
        self.geometry == other.geometry
            && self.layers == other.layers
            && self.defaults == other.defaults
            && self.refused == other.refused
            && self.tiles.len() == other.tiles.len()
            && self
                .tiles
                .iter()
                .zip(&other.tiles)
                .all(|(a, b)| match (a, b) {
                    (Some(a), Some(b)) => Arc::ptr_eq(a, b),
                    (None, None) => true,
                    _ => false,
                })
    }

    fn tile(&self, key: TileKey) -> Option<&Arc<Tile>> {
        let g = &self.geometry;
        let (tx, ty) = (
            key.tx as i64 - g.tile_x0 as i64,
            key.ty as i64 - g.tile_y0 as i64,
        );
        if tx < 0 || ty < 0 || tx >= g.tiles_w as i64 || ty >= g.tiles_h as i64 {
            return None;
        }
        self.tiles[ty as usize * g.tiles_w as usize + tx as usize].as_ref()
    }

    pub fn view(&self) -> GridView<'_> {
        GridView {
            geometry: self.geometry,
            layers: self.layers as u32,
            defaults: RSlice::from_slice(&self.defaults),
            tiles: RSlice::from_slice(&self.ptrs),
        }
    }

    /// Grows the tile table so that it covers `keys`, with slack so growth is amortised. Keys
    /// outside [`MAX_TILE_COORD`], or that would make the table wider or taller than
    /// [`MAX_TABLE_TILES`], are left out (in order: the first keys win) and counted.
    fn cover(&mut self, keys: &[TileKey]) {
        let g = self.geometry;
        let mut bounds = (g.tiles_w != 0).then_some((
            g.tile_x0,
            g.tile_y0,
            g.tile_x0 + g.tiles_w as i32,
            g.tile_y0 + g.tiles_h as i32,
        ));
        let old = bounds;
        for k in keys {
            let far = |c: i32| c.unsigned_abs() > MAX_TILE_COORD as u32;
            if far(k.tx) || far(k.ty) {
                self.refused += 1;
                continue;
            }
            let (x0, y0, x1, y1) = match bounds {
                None => (k.tx, k.ty, k.tx + 1, k.ty + 1),
                Some((x0, y0, x1, y1)) => (
                    x0.min(k.tx),
                    y0.min(k.ty),
                    x1.max(k.tx + 1),
                    y1.max(k.ty + 1),
                ),
            };
            if x1 - x0 > MAX_TABLE_TILES || y1 - y0 > MAX_TABLE_TILES {
                self.refused += 1;
                continue;
            }
            bounds = Some((x0, y0, x1, y1));
        }
        let Some((mut x0, mut y0, mut x1, mut y1)) = bounds else {
            return;
        };
        if old == bounds {
            return;
        }
        let (ox0, oy0, ox1, oy1) = old.unwrap_or((x0, y0, x1, y1));
        // Slack on the sides that grew, as far as the bound allows.
        const SLACK: i32 = 4;
        let room_x = MAX_TABLE_TILES - (x1 - x0);
        let room_y = MAX_TABLE_TILES - (y1 - y0);
        if x0 < ox0 {
            x0 -= SLACK.min(room_x);
        }
        if x1 > ox1 {
            x1 += SLACK.min(MAX_TABLE_TILES - (x1 - x0));
        }
        if y0 < oy0 {
            y0 -= SLACK.min(room_y);
        }
        if y1 > oy1 {
            y1 += SLACK.min(MAX_TABLE_TILES - (y1 - y0));
        }
        let (w, h) = ((x1 - x0) as usize, (y1 - y0) as usize);
        let mut tiles = vec![None; w * h];
        for (slot, t) in self.tiles.drain(..).enumerate() {
            if let Some(t) = t {
                let tx = g.tile_x0 + (slot % g.tiles_w as usize) as i32;
                let ty = g.tile_y0 + (slot / g.tiles_w as usize) as i32;
                tiles[(ty - y0) as usize * w + (tx - x0) as usize] = Some(t);
            }
        }
        self.tiles = tiles;
        self.geometry = GridGeometry {
            resolution: g.resolution,
            tile_x0: x0,
            tile_y0: y0,
            tiles_w: w as u32,
            tiles_h: h as u32,
        };
        self.ptrs = self
            .tiles
            .iter()
            .map(|t| TilePtr(t.as_ref().map_or(std::ptr::null(), |t| t.0.as_ptr())))
            .collect();
    }

    /// A writable view of exactly the tiles in `keys`: missing tiles are created with the
    /// defaults, shared tiles are copied first, every other tile is not writable. Keys beyond
    /// the bounds ([`MAX_TABLE_TILES`], [`MAX_TILE_COORD`]) are not writable either.
    pub fn view_mut(&mut self, keys: &[TileKey]) -> GridViewMut<'_> {
        self.cover(keys);
        let g = self.geometry;
        if self.scratch_geometry == Some(g) && self.scratch_mut.len() == self.tiles.len() {
            for &slot in &self.scratch_set {
                self.scratch_mut[slot] = TilePtrMut(std::ptr::null_mut());
            }
        } else {
            self.scratch_mut.clear();
            self.scratch_mut
                .resize(self.tiles.len(), TilePtrMut(std::ptr::null_mut()));
            self.scratch_geometry = Some(g);
        }
        self.scratch_set.clear();
        for k in keys {
            let (tx, ty) = (
                k.tx as i64 - g.tile_x0 as i64,
                k.ty as i64 - g.tile_y0 as i64,
            );
            if tx < 0 || ty < 0 || tx >= g.tiles_w as i64 || ty >= g.tiles_h as i64 {
                continue; // refused by `cover`
            }
            let slot = ty as usize * g.tiles_w as usize + tx as usize;
            let tile = self.tiles[slot].get_or_insert_with(|| {
                let mut cells = Vec::with_capacity(self.layers * TILE_CELLS);
                for _ in 0..TILE_CELLS {
                    cells.extend_from_slice(&self.defaults);
                }
                Arc::new(Tile(cells.into_boxed_slice()))
            });
            let ptr = Arc::make_mut(tile).0.as_mut_ptr();
            self.ptrs[slot] = TilePtr(ptr);
            self.scratch_mut[slot] = TilePtrMut(ptr);
            self.scratch_set.push(slot);
        }
        GridViewMut {
            geometry: g,
            layers: self.layers as u32,
            defaults: RSlice::from_slice(&self.defaults),
            tiles: RSlice::from_slice(&self.scratch_mut),
        }
    }

    /// Occupancy raster of the written area: row-major from the lowest y, NaN where a cell
    /// was never observed (`unknown(cell)` decides from the cell's layers).
    pub fn occupancy_raster(&self, unknown: impl Fn(&[f32]) -> bool) -> Option<Raster> {
        rasterize(&self.view(), unknown)
    }
}

/// A grid's content as plain data, for saved states (`slam run --save-state`,
/// docs/saved-state.md): the tile table's place and size, the defaults, and every written
/// tile with its cells. [`TiledGrid::from_state`] rebuilds the very grid (same table, so
/// it grows the same way afterwards) and checks every size against the table before it
/// allocates anything.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GridState {
    pub resolution: f64,
    pub tile_x0: i32,
    pub tile_y0: i32,
    pub tiles_w: u32,
    pub tiles_h: u32,
    pub defaults: Vec<f32>,
    /// Written tiles in table order: key and `defaults.len() · TILE_CELLS` cells.
    pub tiles: Vec<(i32, i32, Vec<f32>)>,
    /// [`TiledGrid::refused_tiles`].
    pub refused: u64,
}

impl GridState {
    /// The content of a view (e.g. a store's composed output grid).
    pub fn of_view(view: &GridView<'_>) -> GridState {
        let g = view.geometry();
        GridState {
            resolution: g.resolution,
            tile_x0: g.tile_x0,
            tile_y0: g.tile_y0,
            tiles_w: g.tiles_w,
            tiles_h: g.tiles_h,
            defaults: view.defaults().to_vec(),
            tiles: view
                .written_tiles()
                .map(|(k, cells)| (k.tx, k.ty, cells.to_vec()))
                .collect(),
            refused: 0,
        }
    }
}

impl TiledGrid {
    /// The grid's content as plain data.
    pub fn to_state(&self) -> GridState {
        GridState {
            refused: self.refused,
            ..GridState::of_view(&self.view())
        }
    }

    /// Rebuilds a grid from [`TiledGrid::to_state`]; a state whose table, tiles or cells do
    /// not fit together is refused, saying what does not fit.
    pub fn from_state(state: &GridState) -> std::result::Result<TiledGrid, GridViewError> {
        let err = |m: String| Err(GridViewError(m));
        if !(state.resolution.is_finite() && state.resolution > 0.0) {
            return err(format!(
                "grid resolution {} is not positive",
                state.resolution
            ));
        }
        if state.defaults.is_empty() {
            return err("a grid needs at least the occupancy layer".into());
        }
        let (w, h) = (state.tiles_w, state.tiles_h);
        if w > MAX_TABLE_TILES as u32 || h > MAX_TABLE_TILES as u32 || (w == 0) != (h == 0) {
            return err(format!(
                "tile table of {w}×{h} tiles (at most {MAX_TABLE_TILES} a side)"
            ));
        }
        let far = |c: i32, n: u32| {
            c.unsigned_abs() > MAX_TILE_COORD as u32
                || (c as i64 + n as i64).unsigned_abs() > MAX_TILE_COORD as u64 + 1
        };
        if far(state.tile_x0, w) || far(state.tile_y0, h) {
            return err(format!(
                "tile table at ({}, {}) lies beyond the tile coordinate bound {MAX_TILE_COORD}",
                state.tile_x0, state.tile_y0
            ));
        }
        let layers = state.defaults.len();
        let mut tiles: Vec<Option<Arc<Tile>>> = vec![None; w as usize * h as usize];
        for (tx, ty, cells) in &state.tiles {
            let (x, y) = (
                *tx as i64 - state.tile_x0 as i64,
                *ty as i64 - state.tile_y0 as i64,
            );
            if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
                return err(format!("tile ({tx}, {ty}) lies outside the tile table"));
            }
            if cells.len() != layers * TILE_CELLS {
                return err(format!(
                    "tile ({tx}, {ty}) holds {} values, not {} ({layers} layers of {TILE_CELLS} cells)",
                    cells.len(),
                    layers * TILE_CELLS
                ));
            }
            let slot = &mut tiles[y as usize * w as usize + x as usize];
            if slot.is_some() {
                return err(format!("tile ({tx}, {ty}) is given twice"));
            }
            *slot = Some(Arc::new(Tile(cells.clone().into_boxed_slice())));
        }
        let ptrs = tiles
            .iter()
            .map(|t| TilePtr(t.as_ref().map_or(std::ptr::null(), |t| t.0.as_ptr())))
            .collect();
        Ok(TiledGrid {
            geometry: GridGeometry {
                resolution: state.resolution,
                tile_x0: state.tile_x0,
                tile_y0: state.tile_y0,
                tiles_w: w,
                tiles_h: h,
            },
            layers,
            defaults: state.defaults.clone(),
            tiles,
            ptrs,
            scratch_mut: Vec::new(),
            scratch_set: Vec::new(),
            scratch_geometry: None,
            refused: state.refused,
        })
    }
}

/// A dense occupancy image cut out of a grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Raster {
    pub width: usize,
    pub height: usize,
    pub resolution: f64,
    /// World position of the lower-left corner of cell (0, 0).
    pub origin_x: f64,
    pub origin_y: f64,
    /// Occupancy in [0, 1], NaN for unknown; row 0 is the lowest y.
    pub cells: Vec<f32>,
}

impl Raster {
    /// The cell containing world point `(x, y)`, if inside the raster.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let fx = ((x - self.origin_x) / self.resolution).floor();
        let fy = ((y - self.origin_y) / self.resolution).floor();
        if fx < 0.0 || fy < 0.0 || fx >= self.width as f64 || fy >= self.height as f64 {
            return None;
        }
        Some((fx as usize, fy as usize))
    }

    /// The value of the cell containing world point `(x, y)`, if inside the raster.
    pub fn value_at(&self, x: f64, y: f64) -> Option<f32> {
        self.cell_of(x, y)
            .map(|(ix, iy)| self.cells[iy * self.width + ix])
    }
}

/// Cuts the written area of a view into a dense raster.
pub fn rasterize(view: &GridView<'_>, unknown: impl Fn(&[f32]) -> bool) -> Option<Raster> {
    let (x0, y0, x1, y1) = view.written_bounds()?;
    let (w, h) = ((x1 - x0) as usize, (y1 - y0) as usize);
    let mut cells = vec![f32::NAN; w * h];
    // Tile by tile rather than cell by cell: one table lookup per tile instead of one per
    // cell (a large map's raster is millions of cells). The same cells, so the same raster.
    let n = view.layers as usize;
    for ty in (y0 >> TILE_SHIFT)..=((y1 - 1) >> TILE_SHIFT) {
        for tx in (x0 >> TILE_SHIFT)..=((x1 - 1) >> TILE_SHIFT) {
            let Some(tile) = view.tile(TileKey { tx, ty }) else {
                continue;
            };
            let (cx0, cx1) = ((tx << TILE_SHIFT).max(x0), ((tx + 1) << TILE_SHIFT).min(x1));
            let (cy0, cy1) = ((ty << TILE_SHIFT).max(y0), ((ty + 1) << TILE_SHIFT).min(y1));
            for iy in cy0..cy1 {
                let row = (iy - y0) as usize * w;
                for ix in cx0..cx1 {
                    let k = in_tile(ix, iy) * n;
                    let c = &tile[k..k + n];
                    if !unknown(c) {
                        cells[row + (ix - x0) as usize] = c[0];
                    }
                }
            }
        }
    }
    let r = view.geometry.resolution;
    Some(Raster {
        width: w,
        height: h,
        resolution: r,
        origin_x: x0 as f64 * r,
        origin_y: y0 as f64 * r,
        cells,
    })
}

/// The part of the segment inside the square |x|, |y| ≤ `lim` (Liang–Barsky), or None when it
/// misses the square or is not finite. A segment inside the square is returned as it is.
fn clip_to_square(x0: f64, y0: f64, x1: f64, y1: f64, lim: f64) -> Option<(f64, f64, f64, f64)> {
    let (dx, dy) = (x1 - x0, y1 - y0);
    if ![x0, y0, x1, y1, dx, dy].iter().all(|v| v.is_finite()) {
        return None;
    }
    if [x0, y0, x1, y1].iter().all(|v| v.abs() <= lim) {
        return Some((x0, y0, x1, y1));
    }
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, x0 + lim),
        (dx, lim - x0),
        (-dy, y0 + lim),
        (dy, lim - y0),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else if p < 0.0 {
            t0 = t0.max(q / p);
        } else {
            t1 = t1.min(q / p);
        }
    }
    (t0 <= t1).then_some((x0 + t0 * dx, y0 + t0 * dy, x0 + t1 * dx, y0 + t1 * dy))
}

/// Walks the cells a segment from (x0, y0) to (x1, y1) crosses — a 4-connected supercover
/// (Amanatides–Woo; slam-constructor's `RegularSquaresGrid::world_to_cells`) — from the cell of
/// the start to the cell of the end inclusive; `visit` learns whether a cell is the end cell.
/// Cell models trace their rays with it. The segment is first clipped to the square of
/// [`MAX_TILE_COORD`] tiles (nothing is visited for a non-finite one), so the walk is
/// bounded whatever the end points.
pub fn cells_on_segment(
    res: f64,
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
    mut visit: impl FnMut(i32, i32, bool),
) {
    let lim = MAX_TILE_COORD as f64 * TILE_SIDE as f64 * res;
    let Some((x0, y0, x1, y1)) = clip_to_square(x0, y0, x1, y1, lim) else {
        return;
    };
    let cell_of = |x: f64, y: f64| (floor_to_i32(x / res), floor_to_i32(y / res));
    let (mut ix, mut iy) = cell_of(x0, y0);
    let (ex, ey) = cell_of(x1, y1);
    let (gx0, gy0, dx, dy) = (x0 / res, y0 / res, (x1 - x0) / res, (y1 - y0) / res);
    let step_x = if ex > ix { 1 } else { -1 };
    let step_y = if ey > iy { 1 } else { -1 };
    let t_delta_x = if dx != 0.0 {
        (1.0 / dx).abs()
    } else {
        f64::INFINITY
    };
    let t_delta_y = if dy != 0.0 {
        (1.0 / dy).abs()
    } else {
        f64::INFINITY
    };
    let mut t_max_x = if dx > 0.0 {
        (ix as f64 + 1.0 - gx0) * t_delta_x
    } else if dx < 0.0 {
        (gx0 - ix as f64) * t_delta_x
    } else {
        f64::INFINITY
    };
    let mut t_max_y = if dy > 0.0 {
        (iy as f64 + 1.0 - gy0) * t_delta_y
    } else if dy < 0.0 {
        (gy0 - iy as f64) * t_delta_y
    } else {
        f64::INFINITY
    };
    loop {
        let last = ix == ex && iy == ey;
        visit(ix, iy, last);
        if last {
            return;
        }
        // Once an axis has reached the end cell, only the other one may move: rounding can
        // then never walk the ray past its end.
        let go_x = if ix == ex {
            false
        } else if iy == ey {
            true
        } else {
            t_max_x < t_max_y
        };
        if go_x {
            ix += step_x;
            t_max_x += t_delta_x;
        } else {
            iy += step_y;
            t_max_y += t_delta_y;
        }
    }
}

/// Tiles crossed by the segment from (x0, y0) to (x1, y1), world metres (Amanatides–Woo
/// traversal at tile granularity); clipped first as in [`cells_on_segment`].
pub fn tiles_on_segment(
    resolution: f64,
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
    out: &mut Vec<TileKey>,
) {
    let side = resolution * TILE_SIDE as f64;
    let Some((x0, y0, x1, y1)) = clip_to_square(x0, y0, x1, y1, MAX_TILE_COORD as f64 * side)
    else {
        return;
    };
    let (gx0, gy0, gx1, gy1) = (x0 / side, y0 / side, x1 / side, y1 / side);
    let (mut tx, mut ty) = (gx0.floor() as i32, gy0.floor() as i32);
    let (ex, ey) = (gx1.floor() as i32, gy1.floor() as i32);
    let (dx, dy) = (gx1 - gx0, gy1 - gy0);
    let step_x = if dx > 0.0 { 1 } else { -1 };
    let step_y = if dy > 0.0 { 1 } else { -1 };
    let t_delta_x = if dx != 0.0 {
        (1.0 / dx).abs()
    } else {
        f64::INFINITY
    };
    let t_delta_y = if dy != 0.0 {
        (1.0 / dy).abs()
    } else {
        f64::INFINITY
    };
    let mut t_max_x = if dx > 0.0 {
        (gx0.floor() + 1.0 - gx0) * t_delta_x
    } else if dx < 0.0 {
        (gx0 - gx0.floor()) * t_delta_x
    } else {
        f64::INFINITY
    };
    let mut t_max_y = if dy > 0.0 {
        (gy0.floor() + 1.0 - gy0) * t_delta_y
    } else if dy < 0.0 {
        (gy0 - gy0.floor()) * t_delta_y
    } else {
        f64::INFINITY
    };
    out.push(TileKey { tx, ty });
    let max_steps = (ex - tx).abs() + (ey - ty).abs();
    for _ in 0..max_steps {
        if t_max_x < t_max_y {
            tx += step_x;
            t_max_x += t_delta_x;
        } else {
            ty += step_y;
            t_max_y += t_delta_y;
        }
        out.push(TileKey { tx, ty });
    }
}

/// The tiles a scan inserted at `pose` can touch: every beam traced from the laser origin
/// to `extension` metres past its end, dilated by `lateral` metres sideways.
/// Sorted and without duplicates.
pub fn scan_footprint(
    scan: &ScanView<'_>,
    pose: &Pose2,
    resolution: f64,
    extension: f64,
    lateral: f64,
) -> Vec<TileKey> {
    let (ox, oy) = scan.origin_in_world(pose);
    let (s, c) = pose.theta.sin_cos();
    let mut out = Vec::with_capacity(scan.beams.len() * 4);
    for b in scan.beams() {
        let (dx, dy) = (
            c * b.dir_x as f64 - s * b.dir_y as f64,
            s * b.dir_x as f64 + c * b.dir_y as f64,
        );
        let len = b.range as f64 + extension;
        tiles_on_segment(resolution, ox, oy, ox + len * dx, oy + len * dy, &mut out);
    }
    out.sort_unstable();
    out.dedup();
    if lateral > 0.0 {
        let n = ((lateral / (resolution * TILE_SIDE as f64)).ceil() as i32).max(1);
        let mut grown = Vec::with_capacity(out.len() * 9);
        for k in &out {
            for dy in -n..=n {
                for dx in -n..=n {
                    grown.push(TileKey {
                        tx: k.tx + dx,
                        ty: k.ty + dy,
                    });
                }
            }
        }
        grown.sort_unstable();
        grown.dedup();
        out = grown;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_to_cell_is_floor_as_i32_within_far_cell() {
        // The rounding module's edge values, and the edges of FAR_CELL itself.
        let far = FAR_CELL as f64;
        let mut specials = crate::rounding::tests::hard_values();
        specials.extend([
            far,
            -far,
            far.next_up(),
            (-far).next_down(),
            far + 0.5,
            -far - 0.5,
        ]);
        for v in specials {
            if v.abs() <= far {
                assert_eq!(floor_to_cell(v), v.floor() as i32, "{v:e}");
            } else if !v.is_nan() {
                assert_eq!(floor_to_cell(v), FAR_CELL * v.signum() as i32, "{v:e}");
            }
        }
        assert_eq!(floor_to_cell(f64::NAN), -FAR_CELL);
        // Beyond ±FAR_CELL both read the default of a grid that has tiles far out.
        let mut g = TiledGrid::new(0.05, vec![0.5]);
        let edge = [
            TileKey {
                tx: MAX_TILE_COORD,
                ty: 0,
            },
            TileKey {
                tx: -MAX_TILE_COORD,
                ty: 0,
            },
        ];
        let mut v = g.view_mut(&edge[..1]);
        v.cell_mut(MAX_TILE_COORD * TILE_SIDE, 0).unwrap()[0] = 0.9;
        let view = g.view();
        for x in [1e12, -1e12, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(
                view.get(0, floor_to_cell(x), 0),
                view.get(0, x.floor() as i32, 0)
            );
            assert_eq!(view.get(0, floor_to_cell(x), 0), 0.5);
        }
        assert_eq!(
            view.get(
                0,
                floor_to_cell((MAX_TILE_COORD * TILE_SIDE) as f64 + 0.5),
                0
            ),
            0.9
        );
    }

    #[test]
    fn written_cells_read_back_and_unwritten_read_defaults() {
        let mut g = TiledGrid::new(0.05, vec![0.5, 0.0]);
        let keys = [TileKey { tx: -1, ty: 2 }, TileKey { tx: 3, ty: 0 }];
        {
            let mut v = g.view_mut(&keys);
            v.cell_mut(-1, 70).unwrap().copy_from_slice(&[0.9, 3.0]);
            v.cell_mut(100, 5).unwrap()[0] = 0.1;
            assert!(
                v.cell_mut(0, 0).is_none(),
                "tile outside the footprint is not writable"
            );
        }
        let v = g.view();
        assert_eq!(v.get(0, -1, 70), 0.9);
        assert_eq!(v.get(1, -1, 70), 3.0);
        assert_eq!(v.get(0, 100, 5), 0.1);
        assert_eq!(v.get(0, 0, 0), 0.5);
        assert_eq!(v.get(1, 10_000, -10_000), 0.0);
        assert_eq!(g.allocated_tiles(), 2);
    }

    #[test]
    fn the_raster_is_every_cell_read_one_by_one() {
        // Scattered tiles on both sides of the origin, two layers, some cells still at the
        // defaults (unknown): the raster built tile by tile must be the cell-by-cell one.
        let mut g = TiledGrid::new(0.05, vec![0.5, 0.0]);
        let keys: Vec<TileKey> = [(-3, 2), (0, 0), (4, -1), (1, 5), (-1, -2)]
            .map(|(tx, ty)| TileKey { tx, ty })
            .to_vec();
        {
            let mut v = g.view_mut(&keys);
            for (n, k) in keys.iter().enumerate() {
                for i in 0..TILE_CELLS as i32 {
                    let (ix, iy) = (k.tx * TILE_SIDE + i % 32, k.ty * TILE_SIDE + i / 32);
                    if (i * 7 + n as i32) % 5 != 0 {
                        let c = v.cell_mut(ix, iy).unwrap();
                        c[0] = (i as f32 * 0.37 + n as f32).fract();
                        c[1] = 1.0;
                    }
                }
            }
        }
        let view = g.view();
        let unknown = |c: &[f32]| c[1] == 0.0;
        let r = rasterize(&view, unknown).unwrap();
        let (x0, y0, x1, y1) = view.written_bounds().unwrap();
        assert_eq!(
            (r.width, r.height),
            ((x1 - x0) as usize, (y1 - y0) as usize)
        );
        let mut known = 0;
        for iy in y0..y1 {
            for ix in x0..x1 {
                let want = view.cell(ix, iy).filter(|c| !unknown(c)).map(|c| c[0]);
                let got = r.cells[(iy - y0) as usize * r.width + (ix - x0) as usize];
                match want {
                    Some(w) => {
                        assert_eq!(got.to_bits(), w.to_bits(), "({ix}, {iy})");
                        known += 1;
                    }
                    None => assert!(got.is_nan(), "({ix}, {iy})"),
                }
            }
        }
        assert!(known > 3 * TILE_CELLS && known < 5 * TILE_CELLS, "{known}");
    }

    #[test]
    fn a_view_writes_only_its_own_footprint_after_earlier_views() {
        // view_mut nulls only the slots its previous view set: a tile of an earlier
        // footprint must not stay writable in a later one, including across a table growth.
        let mut g = TiledGrid::new(0.05, vec![0.5]);
        let a = [TileKey { tx: 0, ty: 0 }, TileKey { tx: 1, ty: 0 }];
        let b = [TileKey { tx: 1, ty: 0 }, TileKey { tx: 0, ty: 1 }];
        let far = [TileKey { tx: -7, ty: 9 }];
        for (keys, not) in [
            (&a[..], &b[1..]),
            (&b[..], &a[..1]),
            (&far[..], &b[..]),
            (&a[..], &far[..]),
        ] {
            let mut v = g.view_mut(keys);
            for &k in keys {
                assert!(!v.tile_ptr_mut(k).is_null(), "{k:?} of {keys:?}");
            }
            for &k in not {
                assert!(v.tile_ptr_mut(k).is_null(), "{k:?} outside {keys:?}");
                assert!(v.cell_mut(k.tx * TILE_SIDE, k.ty * TILE_SIDE).is_none());
            }
        }
    }

    #[test]
    fn a_writable_tile_pointer_is_where_cell_mut_writes() {
        let mut g = TiledGrid::new(0.05, vec![0.5, 0.0]);
        let keys = [TileKey { tx: -1, ty: 2 }, TileKey { tx: 3, ty: 0 }];
        let mut v = g.view_mut(&keys);
        for k in keys {
            let tile = v.tile_ptr_mut(k);
            assert!(!tile.is_null());
            for (ix, iy) in [(0, 0), (31, 0), (0, 31), (5, 17), (31, 31)] {
                let (cx, cy) = (k.tx * TILE_SIDE + ix, k.ty * TILE_SIDE + iy);
                let cell = v.cell_mut(cx, cy).unwrap().as_mut_ptr();
                // The layout `GridView::tile` documents: cell-major, rows of 32 cells.
                assert_eq!(
                    cell,
                    tile.wrapping_add(((iy * TILE_SIDE + ix) * 2) as usize)
                );
            }
        }
        // Not in the footprint, outside the table, and far outside it: nothing to write.
        for k in [
            TileKey { tx: 0, ty: 0 },
            TileKey { tx: 4, ty: 0 },
            TileKey {
                tx: i32::MIN,
                ty: i32::MAX,
            },
        ] {
            assert!(v.tile_ptr_mut(k).is_null(), "{k:?}");
        }
    }

    fn geometry(tiles_w: u32, tiles_h: u32) -> GridGeometry {
        GridGeometry {
            resolution: 0.05,
            tile_x0: -1,
            tile_y0: 0,
            tiles_w,
            tiles_h,
        }
    }

    #[test]
    fn a_view_of_caller_held_tiles_reads_what_they_hold() {
        let mut a = vec![0.5f32; 2 * TILE_CELLS];
        // Cell (-32 + 3, 4) of tile (-1, 0), layer 1.
        a[(4 * TILE_SIDE as usize + 3) * 2 + 1] = 7.0;
        let mut table = Vec::new();
        let v = GridView::new(
            geometry(2, 1),
            &[0.5, 0.0],
            &[Some(&a[..]), None],
            &mut table,
        )
        .unwrap();
        assert_eq!(v.get(1, -29, 4), 7.0);
        assert_eq!(v.get(1, 5, 5), 0.0, "an unwritten tile reads the defaults");
        assert_eq!(v.get(0, 1000, 5), 0.5, "outside the table too");
        assert_eq!(v.cell(-29, 4), Some(&[0.5, 7.0][..]));
        assert_eq!(
            v.tile(TileKey { tx: -1, ty: 0 }).map(<[f32]>::len),
            Some(2 * TILE_CELLS)
        );
        assert!(v.tile(TileKey { tx: 0, ty: 0 }).is_none());
        let keys: Vec<TileKey> = v.written_tiles().map(|(k, _)| k).collect();
        assert_eq!(keys, [TileKey { tx: -1, ty: 0 }]);

        let mut b = vec![0.5f32; TILE_CELLS];
        let mut table = Vec::new();
        let mut w = GridViewMut::new(
            geometry(2, 1),
            &[0.5],
            vec![None, Some(&mut b[..])],
            &mut table,
        )
        .unwrap();
        assert!(w.cell_mut(-29, 4).is_none(), "not writable");
        w.cell_mut(3, 4).unwrap()[0] = 0.9;
        assert_eq!(w.get(0, 3, 4), 0.9);
        assert_eq!(b[4 * TILE_SIDE as usize + 3], 0.9);
    }

    #[test]
    fn the_checked_constructors_refuse_parts_that_do_not_fit_together() {
        let one = vec![0.5f32; TILE_CELLS];
        let two = vec![0.5f32; 2 * TILE_CELLS];
        let refused = |g: GridGeometry, defaults: &[f32], tiles: &[Option<&[f32]>]| {
            let mut table = Vec::new();
            GridView::new(g, defaults, tiles, &mut table)
                .map(|_| ())
                .unwrap_err()
                .to_string()
        };
        // A tile shorter than the view's layers need: reads of layer 1 would leave it.
        let e = refused(geometry(1, 1), &[0.5, 0.0], &[Some(&one[..])]);
        assert!(
            e.contains("tile 0 holds 1024 values") && e.contains("2048"),
            "{e}"
        );
        // A longer one is refused too: its cells would be read at the wrong places.
        let e = refused(geometry(1, 1), &[0.5], &[Some(&two[..])]);
        assert!(e.contains("tile 0 holds 2048"), "{e}");
        // A table with fewer (or more) slots than the geometry's tiles.
        let e = refused(geometry(2, 2), &[0.5], &[Some(&one[..])]);
        assert!(e.contains("2 × 2 tiles has 4 slots; got 1"), "{e}");
        let e = refused(geometry(0, 0), &[0.5], &[None]);
        assert!(e.contains("got 1"), "{e}");
        // No layer at all.
        let e = refused(geometry(1, 1), &[], &[None]);
        assert!(e.contains("at least one layer"), "{e}");
        // A resolution reads cannot be placed with.
        for r in [0.0, -0.05, f64::NAN, f64::INFINITY] {
            let g = GridGeometry {
                resolution: r,
                ..geometry(1, 1)
            };
            let e = refused(g, &[0.5], &[None]);
            assert!(e.contains("resolution"), "{r}: {e}");
        }
        // A table whose cell indices leave i32.
        let g = GridGeometry {
            tile_x0: i32::MAX - 1,
            ..geometry(1, 1)
        };
        assert!(refused(g, &[0.5], &[None]).contains("beyond i32"));
        // The unsafe constructor still checks what it can: one default per layer.
        let ptrs = [TilePtr::NULL];
        // SAFETY: the only tile pointer is null.
        let e = unsafe { GridView::from_raw_parts(geometry(1, 1), 2, &[0.5], &ptrs) }
            .map(|_| ())
            .unwrap_err();
        assert!(e.0.contains("one default per layer; got 1"), "{e}");
        let mut short = vec![0.5f32; TILE_CELLS];
        let mut table = Vec::new();
        let e = GridViewMut::new(
            geometry(1, 1),
            &[0.5, 0.0],
            vec![Some(&mut short[..])],
            &mut table,
        )
        .map(|_| ())
        .unwrap_err();
        assert!(e.0.contains("tile 0 holds 1024 values"), "{e}");
    }

    #[test]
    #[should_panic(expected = "layer 2 of a 2-layer grid view")]
    fn reading_a_layer_the_view_does_not_have_panics() {
        let mut g = TiledGrid::new(0.05, vec![0.5, 0.0]);
        g.view_mut(&[TileKey { tx: 0, ty: 0 }]);
        // The last cell of the tile: layer 2 would be past the tile's end.
        g.view().get(2, TILE_SIDE - 1, TILE_SIDE - 1);
    }

    #[test]
    fn clones_share_tiles_until_written() {
        let mut a = TiledGrid::new(0.1, vec![0.5]);
        let k = [TileKey { tx: 0, ty: 0 }, TileKey { tx: 1, ty: 0 }];
        a.view_mut(&k).cell_mut(1, 1).unwrap()[0] = 1.0;
        let mut b = a.clone();
        assert!(a.shares_tile_with(&b, k[0]) && a.shares_tile_with(&b, k[1]));
        b.view_mut(&k[..1]).cell_mut(2, 2).unwrap()[0] = 0.0;
        assert!(!a.shares_tile_with(&b, k[0]), "written tile was copied");
        assert!(a.shares_tile_with(&b, k[1]), "unwritten tile still shared");
        assert_eq!(a.view().get(0, 2, 2), 0.5);
        assert_eq!(b.view().get(0, 2, 2), 0.0);
        assert_eq!(b.view().get(0, 1, 1), 1.0);
    }

    #[test]
    fn growth_keeps_contents() {
        let mut g = TiledGrid::new(0.1, vec![0.5]);
        g.view_mut(&[TileKey { tx: 0, ty: 0 }])
            .cell_mut(3, 4)
            .unwrap()[0] = 0.25;
        g.view_mut(&[TileKey { tx: -19, ty: 15 }])
            .cell_mut(-600, 490)
            .unwrap()[0] = 0.75;
        let v = g.view();
        assert_eq!(v.get(0, 3, 4), 0.25);
        assert_eq!(v.get(0, -600, 490), 0.75);
    }

    #[test]
    fn segment_traversal_is_connected_and_reaches_the_end() {
        let mut out = Vec::new();
        tiles_on_segment(0.05, 0.3, -0.2, -7.9, 12.4, &mut out);
        let side = 0.05 * 32.0;
        assert_eq!(out[0], TileKey { tx: 0, ty: -1 });
        assert_eq!(
            *out.last().unwrap(),
            TileKey {
                tx: (-7.9f64 / side).floor() as i32,
                ty: (12.4f64 / side).floor() as i32
            }
        );
        for w in out.windows(2) {
            assert_eq!((w[0].tx - w[1].tx).abs() + (w[0].ty - w[1].ty).abs(), 1);
        }
    }

    #[test]
    fn bilinear_interpolates_between_centres() {
        let mut g = TiledGrid::new(1.0, vec![0.0]);
        {
            let mut v = g.view_mut(&[TileKey { tx: 0, ty: 0 }]);
            v.cell_mut(1, 1).unwrap()[0] = 1.0;
        }
        let v = g.view();
        assert!((v.occupancy_bilinear(1.5, 1.5) - 1.0).abs() < 1e-12);
        assert!((v.occupancy_bilinear(1.0, 1.5) - 0.5).abs() < 1e-12);
        assert!((v.occupancy_bilinear(1.0, 1.0) - 0.25).abs() < 1e-12);
    }

    #[test]
    fn growth_stops_at_the_table_bound_and_counts_what_it_refuses() {
        let mut g = TiledGrid::new(0.05, vec![0.5]);
        g.view_mut(&[TileKey { tx: 0, ty: 0 }])
            .cell_mut(1, 1)
            .unwrap()[0] = 0.9;
        // A tile 31 km away (a reading at 31 km) would need a 20000-tile-wide table.
        let far = TileKey { tx: 20_000, ty: 0 };
        assert!(g.view_mut(&[far]).cell_mut(20_000 * 32, 0).is_none());
        assert_eq!(g.refused_tiles(), 1);
        assert_eq!(g.allocated_tiles(), 1);
        let geo = g.geometry();
        assert!(geo.tiles_w as i32 <= MAX_TABLE_TILES && geo.tiles_h as i32 <= MAX_TABLE_TILES);
        // The farthest tile that still fits is accepted; one more is refused.
        let edge = TileKey {
            tx: MAX_TABLE_TILES - 1,
            ty: -(MAX_TABLE_TILES - 1),
        };
        let mut v = g.view_mut(&[
            edge,
            TileKey {
                tx: MAX_TABLE_TILES,
                ty: 0,
            },
        ]);
        assert!(
            v.cell_mut((MAX_TABLE_TILES - 1) * 32, -(MAX_TABLE_TILES - 1) * 32)
                .is_some()
        );
        assert!(v.cell_mut(MAX_TABLE_TILES * 32, 0).is_none());
        assert_eq!(g.refused_tiles(), 2);
        let geo = g.geometry();
        assert_eq!(
            (geo.tiles_w as i32, geo.tiles_h as i32),
            (MAX_TABLE_TILES, MAX_TABLE_TILES)
        );
        // Keys at the ends of i32 are refused without overflow.
        for k in [i32::MIN, i32::MAX] {
            g.view_mut(&[TileKey { tx: k, ty: k }]);
        }
        assert_eq!(g.refused_tiles(), 4);
        assert_eq!(g.view().get(0, 1, 1), 0.9, "contents survive");
        assert_eq!(g.allocated_tiles(), 2);
    }

    #[test]
    fn far_and_non_finite_segments_are_clipped() {
        let mut visits = 0u64;
        cells_on_segment(0.05, f64::NAN, 0.0, 1.0, 1.0, |_, _, _| visits += 1);
        assert_eq!(visits, 0, "a non-finite segment visits nothing");
        // A ray to 1e30 m walks only the cells of the coordinate square.
        let mut visits = 0u64;
        let mut last = (0, 0);
        cells_on_segment(1.0, 0.5, 0.5, 1e30, 0.5, |ix, iy, _| {
            visits += 1;
            last = (ix, iy);
        });
        let lim = (MAX_TILE_COORD * TILE_SIDE) as u64;
        assert!(visits <= lim + 2, "{visits} cells");
        assert_eq!(last, (MAX_TILE_COORD * TILE_SIDE, 0));
        let mut out = Vec::new();
        tiles_on_segment(0.05, 0.0, 0.0, -1e30, 3e29, &mut out);
        assert!(
            out.len() as u64 <= 2 * MAX_TILE_COORD as u64 + 2,
            "{}",
            out.len()
        );
        out.clear();
        tiles_on_segment(0.05, 1e30, 1e30, 2e30, 1e30, &mut out);
        assert!(out.is_empty(), "a segment outside the square has no tiles");
        // Segments inside are untouched: the same tiles as before the clip existed.
        tiles_on_segment(0.05, 0.3, -0.2, -7.9, 12.4, &mut out);
        assert_eq!(out[0], TileKey { tx: 0, ty: -1 });
    }
}
