use super::*;
use slam_core::Pose2;

fn sample() -> SavedState {
    let mut grid = TiledGrid::new(0.05, vec![0.5, 0.0]);
    {
        let keys = [
            slam_core::grid::TileKey { tx: -2, ty: 3 },
            slam_core::grid::TileKey { tx: 1, ty: 0 },
        ];
        let mut v = grid.view_mut(&keys);
        v.cell_mut(-50, 100).expect("writable")[0] = 0.9;
        v.cell_mut(40, 5).expect("writable")[1] = 3.0;
    }
    let settings = "[map_store]\nplugin = \"single\"\n";
    SavedState {
        header: StateHeader {
            pipeline_hash: pipeline_hash(settings),
            pipeline_name: "tinySLAM".into(),
            pipeline: settings.into(),
            store: "single".into(),
            store_version: "0.1.0".into(),
            cell_model: "tinyslam".into(),
            written_by: "test".into(),
        },
        output_grid: grid.to_state(),
        trajectory: vec![TrajectoryPoint {
            scan_index: 3,
            stamp: 1.5,
            pose: Pose2::new(1.0, -2.0, 0.25),
        }],
        store: vec![1, 2, 3],
    }
}

#[test]
fn a_state_reads_back_as_written_and_writes_the_same_bytes() {
    let s = sample();
    let bytes = s.to_bytes().unwrap();
    let back = SavedState::from_bytes(&bytes, "x").unwrap();
    assert_eq!(back, s);
    assert_eq!(back.to_bytes().unwrap(), bytes);
    // The grid rebuilt from the state is the grid that was saved, cell for cell.
    let g = back.grid().unwrap();
    assert_eq!(g.view().occupancy(-50, 100), 0.9);
    assert_eq!(g.view().get(1, 40, 5), 3.0);
    assert_eq!(g.to_state(), s.output_grid);
}

#[test]
fn another_format_version_is_refused_naming_both() {
    let mut bytes = sample().to_bytes().unwrap();
    for v in [FORMAT_VERSION - 1, FORMAT_VERSION + 1] {
        bytes[8..12].copy_from_slice(&v.to_le_bytes());
        let e = SavedState::from_bytes(&bytes, "old.state").unwrap_err();
        assert!(
            e.contains(&format!("format version {v}"))
                && e.contains(&format!("reads version {FORMAT_VERSION}"))
                && e.starts_with("old.state: "),
            "{e}"
        );
    }
}

#[test]
fn every_truncation_and_a_flipped_byte_are_refused() {
    let bytes = sample().to_bytes().unwrap();
    for n in 0..bytes.len() {
        let e = SavedState::from_bytes(&bytes[..n], "cut").unwrap_err();
        assert!(e.contains("truncated"), "{n}: {e}");
    }
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(
        SavedState::from_bytes(&longer, "x")
            .unwrap_err()
            .contains("corrupt")
    );
    for at in [PREFIX_LEN, bytes.len() / 2, bytes.len() - 1] {
        let mut b = bytes.clone();
        b[at] ^= 0x40;
        let e = SavedState::from_bytes(&b, "x").unwrap_err();
        assert!(e.contains("checksum"), "{e}");
    }
    let mut b = bytes.clone();
    b[0] = b'X';
    assert!(
        SavedState::from_bytes(&b, "x")
            .unwrap_err()
            .contains("not a saved state")
    );
}

#[test]
fn a_declared_length_beyond_the_file_allocates_nothing() {
    // A body length of 2^63 is refused from the prefix, before anything is read.
    let mut bytes = sample().to_bytes().unwrap();
    bytes[12..20].copy_from_slice(&(1u64 << 63).to_le_bytes());
    assert!(
        SavedState::from_bytes(&bytes, "x")
            .unwrap_err()
            .contains("truncated")
    );
}

#[test]
fn another_family_is_refused() {
    let s = sample();
    assert!(s.check_family("f", "single", "tinyslam").is_ok());
    let e = s.check_family("f", "submap_graph", "tinyslam").unwrap_err();
    assert!(
        e.contains("`single`") && e.contains("`submap_graph`"),
        "{e}"
    );
    let e = s.check_family("f", "single", "odds").unwrap_err();
    assert!(e.contains("cell model"), "{e}");
}

#[test]
fn store_bytes_of_another_store_or_version_are_refused() {
    let bytes = encode_store("single", 1, &(5u32, vec![1.0f64])).unwrap();
    let back: (u32, Vec<f64>) = decode_store("single", 1, &bytes).unwrap();
    assert_eq!(back, (5, vec![1.0]));
    let e = decode_store::<(u32, Vec<f64>)>("particles", 1, &bytes).unwrap_err();
    assert!(e.0.contains("`single` state"), "{}", e.0);
    let e = decode_store::<(u32, Vec<f64>)>("single", 2, &bytes).unwrap_err();
    assert!(e.0.contains("version 1"), "{}", e.0);
    let e = decode_store::<(u32, Vec<f64>)>("single", 1, &bytes[..bytes.len() - 1]).unwrap_err();
    assert!(e.0.contains("corrupt"), "{}", e.0);
}

#[test]
fn grid_states_that_do_not_fit_are_refused() {
    let good = sample().output_grid;
    let mut s = good.clone();
    s.tiles[0].2.pop();
    assert!(TiledGrid::from_state(&s).unwrap_err().0.contains("values"));
    let mut s = good.clone();
    s.tiles[0].0 = s.tile_x0 + s.tiles_w as i32;
    assert!(TiledGrid::from_state(&s).unwrap_err().0.contains("outside"));
    let mut s = good.clone();
    s.tiles_w = u32::MAX;
    assert!(
        TiledGrid::from_state(&s)
            .unwrap_err()
            .0
            .contains("tile table")
    );
    let mut s = good;
    let t = s.tiles[0].clone();
    s.tiles.push(t);
    assert!(TiledGrid::from_state(&s).unwrap_err().0.contains("twice"));
}
