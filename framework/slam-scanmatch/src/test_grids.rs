//! Grids for the tests of the searches here and of the crates that run them (slam-submaps):
//! one fixture, so their expected figures are about the same maps.

use slam_core::grid::{TileKey, TiledGrid};
use slam_core::rng::{stream, uniform01};

/// A grid of 128 × 128 cells around the origin, each set to `value()`, row by row.
pub fn grid_of(mut value: impl FnMut() -> f32) -> TiledGrid {
    let mut g = TiledGrid::new(0.05, vec![0.5]);
    let keys: Vec<TileKey> = (-2..2)
        .flat_map(|tx| (-2..2).map(move |ty| TileKey { tx, ty }))
        .collect();
    let mut v = g.view_mut(&keys);
    for iy in -64..64 {
        for ix in -64..64 {
            v.cell_mut(ix, iy).unwrap()[0] = value();
        }
    }
    g
}

/// A random grid: blobs of occupied cells on observed free space, some cells left unknown.
pub fn random_grid(seed: u64) -> TiledGrid {
    let mut rng = stream(seed, &[1]);
    grid_of(|| {
        let r = uniform01(&mut rng) as f32;
        if r < 0.1 {
            0.5 // unknown
        } else if r < 0.3 {
            0.6 + 0.3 * uniform01(&mut rng) as f32
        } else {
            0.1 + 0.3 * uniform01(&mut rng) as f32
        }
    })
}

/// Seeded values in [0, 1) for the tests' random inputs (the project's seeded stream).
pub fn unit_values(seed: u64) -> impl FnMut() -> f64 {
    let mut rng = stream(seed, &[2]);
    move || uniform01(&mut rng)
}
