//! What a plugin library offers: descriptions of its plugins and constructors for them.

use std::fmt;

use abi_stable::StableAbi;

use crate::capabilities::{Capabilities, Capability};
use crate::error::{Result, SlamError};
use crate::params::{ParamSpec, ParamValues, Params};
use crate::stages::{CellModel, Fusion, MapStore, Optimizer, ScanMatcher, Tracker};

/// The six stage kinds, named as the tables of a pipeline file.
#[repr(u8)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum StageKind {
    Tracker,
    ScanMatcher,
    CellModel,
    Fusion,
    MapStore,
    Optimizer,
}

impl StageKind {
    pub const ALL: [StageKind; 6] = [
        StageKind::Tracker,
        StageKind::ScanMatcher,
        StageKind::CellModel,
        StageKind::Fusion,
        StageKind::MapStore,
        StageKind::Optimizer,
    ];

    /// The pipeline table that configures this stage.
    pub fn table(&self) -> &'static str {
        match self {
            StageKind::Tracker => "tracker",
            StageKind::ScanMatcher => "scan_matcher",
            StageKind::CellModel => "cell_model",
            StageKind::Fusion => "fusion",
            StageKind::MapStore => "map_store",
            StageKind::Optimizer => "optimizer",
        }
    }

    pub fn from_table(name: &str) -> Option<StageKind> {
        StageKind::ALL.into_iter().find(|k| k.table() == name)
    }
}

impl fmt::Display for StageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            StageKind::Tracker => "tracker",
            StageKind::ScanMatcher => "scan matcher",
            StageKind::CellModel => "grid cell model",
            StageKind::Fusion => "fusion",
            StageKind::MapStore => "map store",
            StageKind::Optimizer => "optimizer",
        })
    }
}

/// A plugin's description.
#[derive(Clone, Debug, PartialEq)]
pub struct PluginInfo {
    pub kind: StageKind,
    pub name: String,
    pub version: String,
    pub summary: String,
    pub params: Vec<ParamSpec>,
    /// What the plugin declares about its behaviour, for the compatibility rules that
    /// `slam check` applies ([`crate::capabilities`]). Declared with
    /// [`with_capabilities`](PluginFactory::with_capabilities).
    pub capabilities: Capabilities,
}

/// A constructed stage.
pub enum Stage {
    Tracker(Box<dyn Tracker>),
    ScanMatcher(Box<dyn ScanMatcher>),
    CellModel(Box<dyn CellModel>),
    Fusion(Box<dyn Fusion>),
    MapStore(Box<dyn MapStore>),
    Optimizer(Box<dyn Optimizer>),
}

impl Stage {
    pub fn kind(&self) -> StageKind {
        match self {
            Stage::Tracker(_) => StageKind::Tracker,
            Stage::ScanMatcher(_) => StageKind::ScanMatcher,
            Stage::CellModel(_) => StageKind::CellModel,
            Stage::Fusion(_) => StageKind::Fusion,
            Stage::MapStore(_) => StageKind::MapStore,
            Stage::Optimizer(_) => StageKind::Optimizer,
        }
    }
}

/// Describes a plugin and builds it from validated parameters and a seed.
pub trait PluginFactory: Send + Sync {
    fn info(&self) -> PluginInfo;
    fn create(&self, params: &ParamValues, seed: u64) -> Result<Stage>;
}

impl dyn PluginFactory {
    /// The same factory, its plugin declaring `capabilities` (each true or false; a later
    /// value for the same capability wins, and what was declared before is kept):
    ///
    /// ```
    /// use slam_core::capabilities::Capability;
    /// # slam_core::params! { pub struct P {} }
    /// # fn make(_: P, _: u64) -> slam_core::Result<slam_core::Stage> { unimplemented!() }
    /// let f = slam_core::factory::<P>(slam_core::StageKind::Tracker, "t", "1", "", make)
    ///     .with_capabilities(&[(Capability::Stochastic, false)]);
    /// assert_eq!(f.info().capabilities.get(Capability::Stochastic), Some(false));
    /// ```
    pub fn with_capabilities(
        self: Box<Self>,
        capabilities: &[(Capability, bool)],
    ) -> Box<dyn PluginFactory> {
        let mut declared = self.info().capabilities;
        for &(c, v) in capabilities {
            declared.set(c, v);
        }
        Box::new(Declared {
            inner: self,
            capabilities: declared,
        })
    }
}

/// A factory whose plugin declares capabilities ([`PluginFactory::with_capabilities`]).
struct Declared {
    inner: Box<dyn PluginFactory>,
    capabilities: Capabilities,
}

impl PluginFactory for Declared {
    fn info(&self) -> PluginInfo {
        PluginInfo {
            capabilities: self.capabilities.clone(),
            ..self.inner.info()
        }
    }

    fn create(&self, params: &ParamValues, seed: u64) -> Result<Stage> {
        self.inner.create(params, seed)
    }
}

struct TypedFactory<P> {
    kind: StageKind,
    name: &'static str,
    version: &'static str,
    summary: &'static str,
    make: fn(P, u64) -> Result<Stage>,
}

impl<P: Params + 'static> PluginFactory for TypedFactory<P> {
    fn info(&self) -> PluginInfo {
        PluginInfo {
            kind: self.kind,
            name: self.name.to_owned(),
            version: self.version.to_owned(),
            summary: self.summary.to_owned(),
            params: P::specs(),
            capabilities: Capabilities::default(),
        }
    }

    fn create(&self, params: &ParamValues, seed: u64) -> Result<Stage> {
        let p = P::from_values(params).map_err(SlamError::new)?;
        let stage = (self.make)(p, seed)?;
        if stage.kind() != self.kind {
            return Err(SlamError::new(format!(
                "plugin `{}` is declared as a {} but built a {}",
                self.name,
                self.kind,
                stage.kind()
            )));
        }
        Ok(stage)
    }
}

/// A factory for a plugin whose parameters are a [`params!`](crate::params!) struct.
pub fn factory<P: Params + 'static>(
    kind: StageKind,
    name: &'static str,
    version: &'static str,
    summary: &'static str,
    make: fn(P, u64) -> Result<Stage>,
) -> Box<dyn PluginFactory> {
    Box::new(TypedFactory {
        kind,
        name,
        version,
        summary,
        make,
    })
}
