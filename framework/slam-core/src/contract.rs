//! The contract fingerprint: what a plugin's compiled code takes from slam-core as constants,
//! which the ABI's layout check cannot see.
//!
//! abi_stable compares the layout of every type that crosses the boundary, but a plugin also
//! bakes slam-core's *conventions* into its machine code: [`GridView::get`] inlines the tile
//! shift and mask, a cell model traces rays clipped at [`MAX_TILE_COORD`], a matcher reads
//! layer 0 as an occupancy probability. A plugin built against a slam-core with 16-cell
//! tiles has the same layouts as the host's and loads, then reads the wrong cells of every
//! grid. So each plugin library carries [`CONTRACT`] as its copy of slam-core computed it,
//! and the host refuses a library whose contract differs from its own
//! ([`Contract::differences`]), naming what differs.
//!
//! Why a fingerprint rather than the geometry in the views: a view that carried its tile
//! shift would make every cell read shift and mask by a loaded value instead of a constant
//! (the matchers' inner loops), would cover only the grid (not the ray clipping or what the
//! layers mean), and would turn a build mistake into a slower run rather than a refusal at
//! load time with the line that says what to rebuild.
//!
//! [`GridView::get`]: crate::grid::GridView::get
//! [`MAX_TILE_COORD`]: crate::grid::MAX_TILE_COORD

use abi_stable::{
    StableAbi,
    std_types::{RSlice, RStr},
};

use crate::grid::{MAX_TILE_COORD, TILE_SHIFT};

/// Raised by hand when a convention of the stage contracts changes that no item of
/// [`CONTRACT`] names: what a field means, the order of stage calls, a unit. Plugins built
/// before the change are then refused at load time instead of misreading the new meaning.
///
/// Version 2: scan matchers may prepare a map and match clouds against it
/// (`ScanMatcher::prepare`, `match_cloud`), map stores take the loop-closure role and are
/// told each step's scan and motion (`MapStore::observe`) before its update.
/// Version 3: a map store in a library takes the loop-closure role through the ABI
/// (`MapStoreAbi::attach_loop_closure`: the role's keys and the host's matchers).
/// Version 4: map stores save and load their state (`MapStore::save_state`, `load_state`:
/// the store's content as bytes, loaded right after `init` by `slam run --continue`) and
/// hand out their final pose graph (`MapStore::final_pose_graph`, for `pose_graph.g2o`).
pub const CONTRACT_VERSION: u32 = 4;

/// How cells lay out their layers: [`CELL_MAJOR_OCCUPANCY_FIRST`] is the only encoding so far.
pub const LAYER_ENCODING: u64 = CELL_MAJOR_OCCUPANCY_FIRST;

/// Cell-major (a cell's layers are contiguous, cell (ix, iy) of a tile at
/// `((iy mod side) · side + ix mod side) · layers`), layer 0 the occupancy probability in
/// [0, 1].
pub const CELL_MAJOR_OCCUPANCY_FIRST: u64 = 1;

/// One named constant of the contract.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Eq)]
pub struct ContractItem {
    pub name: RStr<'static>,
    pub value: u64,
}

/// A contract fingerprint: its version and named constants. Its layout never changes, so
/// a library built against another contract still loads far enough to be told apart by it;
/// new items are added to the list, not to the struct.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Eq)]
pub struct Contract {
    pub version: u32,
    pub items: RSlice<'static, ContractItem>,
}

const fn item(name: &'static str, value: u64) -> ContractItem {
    ContractItem {
        name: RStr::from_str(name),
        value,
    }
}

/// Which robust kernels [`RobustKernel`](crate::stages::RobustKernel) has, with the losses of
/// [`robust_loss`](crate::pose_graph::robust_loss): 1 = Huber; 2 = Huber and Cauchy; 3 = Huber,
/// Cauchy and Geman–McClure. An
/// optimizer plugin compiled against another set misreads the variants it does not know.
pub const ROBUST_KERNELS: u64 = 3;

static ITEMS: [ContractItem; 5] = [
    item("tile_shift", TILE_SHIFT as u64),
    item("cell_value_bytes", std::mem::size_of::<f32>() as u64),
    item("layer_encoding", LAYER_ENCODING),
    item("max_tile_coord", MAX_TILE_COORD as u64),
    item("robust_kernels", ROBUST_KERNELS),
];

/// The contract of this build of slam-core.
pub static CONTRACT: Contract = Contract {
    version: CONTRACT_VERSION,
    items: RSlice::from_slice(&ITEMS),
};

/// How a contract item reads in a message: "32×32-cell tiles (TILE_SHIFT 5)".
pub fn describe(name: &str, value: Option<u64>) -> String {
    let Some(v) = value else {
        return format!("no `{name}`");
    };
    match name {
        "tile_shift" if v < 16 => format!("{0}×{0}-cell tiles (TILE_SHIFT {v})", 1u64 << v),
        "cell_value_bytes" => format!("{v}-byte cell values"),
        "layer_encoding" if v == CELL_MAJOR_OCCUPANCY_FIRST => {
            "cell-major layers with the occupancy probability first (layer encoding 1)".to_owned()
        }
        "layer_encoding" => format!("layer encoding {v}"),
        "max_tile_coord" => format!("tile coordinates up to {v} (MAX_TILE_COORD)"),
        "robust_kernels" if v == 1 => {
            "the Huber robust kernel only (robust kernel set 1)".to_owned()
        }
        "robust_kernels" if v == 2 => {
            "the Huber and Cauchy robust kernels (robust kernel set 2)".to_owned()
        }
        "robust_kernels" if v == 3 => {
            "the Huber, Cauchy and Geman–McClure robust kernels (robust kernel set 3)".to_owned()
        }
        "robust_kernels" => format!("robust kernel set {v}"),
        _ => format!("{name} = {v}"),
    }
}

impl Contract {
    pub fn get(&self, name: &str) -> Option<u64> {
        self.items
            .iter()
            .find(|i| i.name.as_str() == name)
            .map(|i| i.value)
    }

    /// What differs between a plugin's contract (`self`) and the host's, one phrase per
    /// difference: "with 16×16-cell tiles (TILE_SHIFT 4); this host uses 32×32-cell tiles
    /// (TILE_SHIFT 5)". Empty when they agree. Items only one side has differ too: a
    /// plugin cannot be trusted with a convention the host does not know, nor the host
    /// with one the plugin was built without.
    pub fn differences(&self, host: &Contract) -> Vec<String> {
        let mut out = Vec::new();
        if self.version != host.version {
            out.push(format!(
                "with stage contract version {}; this host uses version {}",
                self.version, host.version
            ));
        }
        let mut names: Vec<&str> = host.items.iter().map(|i| i.name.as_str()).collect();
        for i in self.items.iter() {
            if !names.contains(&i.name.as_str()) {
                names.push(i.name.as_str());
            }
        }
        for name in names {
            let (theirs, ours) = (self.get(name), host.get(name));
            if theirs != ours {
                out.push(format!(
                    "with {}; this host uses {}",
                    describe(name, theirs),
                    describe(name, ours)
                ));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_contract_agrees_with_itself_and_names_what_differs() {
        assert!(CONTRACT.differences(&CONTRACT).is_empty());
        static OTHER: [ContractItem; 6] = [
            item("tile_shift", 4),
            item("cell_value_bytes", 4),
            item("layer_encoding", LAYER_ENCODING),
            item("max_tile_coord", MAX_TILE_COORD as u64),
            item("robust_kernels", 1),
            item("tile_order", 2),
        ];
        let other = Contract {
            version: CONTRACT_VERSION,
            items: RSlice::from_slice(&OTHER),
        };
        assert_eq!(
            other.differences(&CONTRACT),
            [
                "with 16×16-cell tiles (TILE_SHIFT 4); this host uses 32×32-cell tiles (TILE_SHIFT 5)",
                "with the Huber robust kernel only (robust kernel set 1); this host uses the Huber, Cauchy and Geman–McClure robust kernels (robust kernel set 3)",
                "with tile_order = 2; this host uses no `tile_order`",
            ]
        );
        let older = Contract {
            version: 0,
            ..CONTRACT
        };
        assert_eq!(
            older.differences(&CONTRACT),
            [format!(
                "with stage contract version 0; this host uses version {CONTRACT_VERSION}"
            )]
        );
    }
}
