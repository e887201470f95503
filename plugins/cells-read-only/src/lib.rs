/*!
Cell model plugin `"read_only"`: the layout of a map that no scan is added to (one
`occupancy` layer, unknown 0.5), for stores that localize on a frozen map
(`frozen_grid_particles`).

Its footprint is empty. The engine asks every hypothesis for its footprint at every processed
scan, and a traced footprint costs a ray per beam: for AMCL's thousands of particles that was
90 % of a run (38.8 of 43 s on the simulated office with `probability_odds`). A store that
hands out insertion targets anyway gets a refusal naming this model at the first scan it
inserts, rather than a map that silently never grows.
*/

use slam_core::grid::{GridViewMut, TileKey};
use slam_core::stages::{CellLayout, CellModel};
use slam_core::{Pose2, Result, ScanView, SlamError, Stage, StageKind, factory};

slam_core::params! {
    /// The `read_only` cell model has no parameters.
    pub struct ReadOnlyParams {}
}

/// The `read_only` cell model.
pub struct ReadOnly;

impl CellModel for ReadOnly {
    fn layout(&self) -> CellLayout {
        CellLayout {
            names: vec!["occupancy".into()],
            defaults: vec![0.5],
        }
    }

    fn footprint(&self, _scan: &ScanView<'_>, _pose: &Pose2, _resolution: f64) -> Vec<TileKey> {
        Vec::new()
    }

    fn integrate(
        &self,
        _grid: &mut GridViewMut<'_>,
        _scan: &ScanView<'_>,
        _pose: &Pose2,
        _quality: f32,
    ) -> Result<()> {
        Err(SlamError::new(
            "the read_only cell model adds no scan to a map; use it with a store that never inserts (frozen_grid_particles), a mapping cell model otherwise",
        ))
    }
}

/// The plugins of this crate, for the host to register.
pub fn plugins() -> Vec<Box<dyn slam_core::PluginFactory>> {
    vec![factory::<ReadOnlyParams>(
        StageKind::CellModel,
        "read_only",
        env!("CARGO_PKG_VERSION"),
        "A frozen map's layout: occupancy only, no footprint, refuses to integrate",
        |_, _seed| Ok(Stage::CellModel(Box::new(ReadOnly))),
    )]
}

#[cfg(test)]
mod tests {
    use super::*;
    use slam_core::grid::TiledGrid;
    use slam_core::scan::Scan;

    #[test]
    fn touches_no_tile_and_refuses_to_write() {
        let scan = Scan::from_points(&[slam_core::stages::CloudPoint { x: 3.0, y: 1.0 }]);
        assert!(
            ReadOnly
                .footprint(&scan.view(), &Pose2::IDENTITY, 0.05)
                .is_empty()
        );
        let mut g = TiledGrid::new(0.05, vec![0.5]);
        let mut v = g.view_mut(&[TileKey { tx: 0, ty: 0 }]);
        let e = ReadOnly
            .integrate(&mut v, &scan.view(), &Pose2::IDENTITY, 1.0)
            .unwrap_err();
        assert!(e.to_string().contains("read_only"), "{e}");
    }
}
