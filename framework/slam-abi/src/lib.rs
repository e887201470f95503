/*!
The stable ABI between the host and plugin libraries loaded at run time.

Plugin authors never see this crate's traits: they implement `slam_core`'s stage traits and
write a cdylib crate whose whole source is `slam_abi::export_plugin!(my_crate::plugins);`.

* [`traits`]: `#[sabi_trait]` mirrors of the six stage traits, over `#[repr(C)]` views.
* [`export`]: plugin side. Wraps native stages in the mirrors and catches every panic, since
  an unwinding panic across the boundary would end the host process.
* [`import`]: host side. Wraps mirrors back into native stages, so the engine cannot tell a
  loaded plugin from a built-in.
* [`SlamPluginLibRef`]: the library's root module; abi_stable checks its whole type layout
  and the crate version when the library is loaded, and the host then compares the
  contract fingerprint it carries ([`slam_core::contract`]): the conventions compiled into
  the plugin that no layout shows, such as the tile size.
*/
#![allow(non_local_definitions)]

pub mod export;
pub mod import;
pub mod traits;
mod types;

pub use types::*;

use abi_stable::{
    StableAbi, declare_root_module_statics,
    library::RootModule,
    package_version_strings,
    sabi_types::VersionStrings,
    std_types::{RResult, RStr, RString, RVec},
};

use slam_core::contract::Contract;
use traits::{CellModelBox, FusionBox, MapStoreBox, OptimizerBox, ScanMatcherBox, TrackerBox};

/// The root module every plugin library exports.
#[repr(C)]
#[derive(StableAbi)]
#[sabi(kind(Prefix(prefix_ref = SlamPluginLibRef)))]
#[sabi(missing_field(panic))]
pub struct SlamPluginLib {
    /// The contract fingerprint of the slam-core the library was built against
    /// ([`slam_core::contract::CONTRACT`] as that copy computed it): the conventions its
    /// compiled code bakes in that the layout check cannot see (tile size, layer encoding,
    /// ...). The host refuses a library whose contract differs from its own.
    pub contract: Contract,
    /// Descriptions of the plugins in this library.
    pub plugins: extern "C" fn() -> RVec<PluginInfoAbi>,
    /// Builds plugin `name` from parameters (a TOML table) and a seed.
    pub create_tracker: extern "C" fn(RStr<'_>, RStr<'_>, u64) -> RResult<TrackerBox, RString>,
    pub create_scan_matcher:
        extern "C" fn(RStr<'_>, RStr<'_>, u64) -> RResult<ScanMatcherBox, RString>,
    pub create_cell_model: extern "C" fn(RStr<'_>, RStr<'_>, u64) -> RResult<CellModelBox, RString>,
    pub create_fusion: extern "C" fn(RStr<'_>, RStr<'_>, u64) -> RResult<FusionBox, RString>,
    pub create_map_store: extern "C" fn(RStr<'_>, RStr<'_>, u64) -> RResult<MapStoreBox, RString>,
    #[sabi(last_prefix_field)]
    pub create_optimizer: extern "C" fn(RStr<'_>, RStr<'_>, u64) -> RResult<OptimizerBox, RString>,
}

impl RootModule for SlamPluginLibRef {
    declare_root_module_statics! {SlamPluginLibRef}
    const BASE_NAME: &'static str = "slam_plugin";
    const NAME: &'static str = "slam_plugin";
    const VERSION_STRINGS: VersionStrings = package_version_strings!();
}

/// Exports the plugins returned by `$factories` (a `fn() -> Vec<Box<dyn PluginFactory>>`)
/// as this cdylib's root module.
#[macro_export]
macro_rules! export_plugin {
    ($factories:path) => {
        #[::abi_stable::export_root_module]
        pub fn slam_plugin_root_module() -> $crate::SlamPluginLibRef {
            $crate::export::library($factories)
        }
    };
}
