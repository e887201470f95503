//! `#[repr(C)]` forms of the contract types that are not already ABI-stable in `slam_core`.

use abi_stable::{
    StableAbi,
    std_types::{ROption, RString, RVec, Tuple2},
};
use slam_core::capabilities::{Capabilities, Capability};
use slam_core::grid::GridViewMut;
use slam_core::params::{ParamKind, ParamSpec, ParamValue};
use slam_core::stages::{CellLayout, GraphEdge, InsertionTarget, OptimizeReport, PoseGraph};
use slam_core::{PluginInfo, Pose2, StageKind};

#[repr(C)]
#[derive(StableAbi, Clone, Debug)]
pub struct CellLayoutAbi {
    pub names: RVec<RString>,
    pub defaults: RVec<f32>,
}

impl From<&CellLayout> for CellLayoutAbi {
    fn from(l: &CellLayout) -> Self {
        CellLayoutAbi {
            names: l.names.iter().map(|s| RString::from(s.as_str())).collect(),
            defaults: l.defaults.iter().copied().collect(),
        }
    }
}

impl From<&CellLayoutAbi> for CellLayout {
    fn from(l: &CellLayoutAbi) -> Self {
        CellLayout {
            names: l.names.iter().map(|s| s.to_string()).collect(),
            defaults: l.defaults.to_vec(),
        }
    }
}

#[repr(C)]
#[derive(StableAbi, Debug)]
pub struct InsertionTargetAbi<'a> {
    pub hypothesis: u32,
    pub pose: Pose2,
    pub quality: f32,
    pub grid: GridViewMut<'a>,
}

impl<'a> From<InsertionTarget<'a>> for InsertionTargetAbi<'a> {
    fn from(t: InsertionTarget<'a>) -> Self {
        InsertionTargetAbi {
            hypothesis: t.hypothesis,
            pose: t.pose,
            quality: t.quality,
            grid: t.grid,
        }
    }
}

impl<'a> From<InsertionTargetAbi<'a>> for InsertionTarget<'a> {
    fn from(t: InsertionTargetAbi<'a>) -> Self {
        InsertionTarget {
            hypothesis: t.hypothesis,
            pose: t.pose,
            quality: t.quality,
            grid: t.grid,
        }
    }
}

#[repr(C)]
#[derive(StableAbi, Clone, Debug)]
pub struct PoseGraphAbi {
    pub poses: RVec<Pose2>,
    pub fixed: RVec<bool>,
    pub edges: RVec<GraphEdge>,
}

impl From<PoseGraph> for PoseGraphAbi {
    fn from(g: PoseGraph) -> Self {
        PoseGraphAbi {
            poses: g.poses.into(),
            fixed: g.fixed.into(),
            edges: g.edges.into(),
        }
    }
}

impl From<PoseGraphAbi> for PoseGraph {
    fn from(g: PoseGraphAbi) -> Self {
        PoseGraph {
            poses: g.poses.into(),
            fixed: g.fixed.into(),
            edges: g.edges.into(),
        }
    }
}

#[repr(C)]
#[derive(StableAbi, Clone, Debug)]
pub struct OptimizeReportAbi {
    pub poses: RVec<Pose2>,
    pub iterations: u32,
    pub initial_cost: f64,
    pub final_cost: f64,
    pub converged: bool,
}

impl From<&OptimizeReport> for OptimizeReportAbi {
    fn from(r: &OptimizeReport) -> Self {
        OptimizeReportAbi {
            poses: r.poses.iter().copied().collect(),
            iterations: r.iterations,
            initial_cost: r.initial_cost,
            final_cost: r.final_cost,
            converged: r.converged,
        }
    }
}

impl From<&OptimizeReportAbi> for OptimizeReport {
    fn from(r: &OptimizeReportAbi) -> Self {
        OptimizeReport {
            poses: r.poses.to_vec(),
            iterations: r.iterations,
            initial_cost: r.initial_cost,
            final_cost: r.final_cost,
            converged: r.converged,
        }
    }
}

pub type StatsAbi = RVec<Tuple2<RString, f64>>;

/// A parameter description; the default travels as a one-value TOML document `v = …`.
#[repr(C)]
#[derive(StableAbi, Clone, Debug)]
pub struct ParamSpecAbi {
    pub name: RString,
    /// 0 float, 1 integer, 2 boolean, 3 string.
    pub kind: u8,
    pub default_toml: RString,
    pub min: ROption<f64>,
    pub max: ROption<f64>,
    pub choices: RVec<RString>,
    pub doc: RString,
}

#[repr(C)]
#[derive(StableAbi, Clone, Debug)]
pub struct PluginInfoAbi {
    pub kind: StageKind,
    pub name: RString,
    pub version: RString,
    pub summary: RString,
    pub params: RVec<ParamSpecAbi>,
    /// Declared capabilities by name ([`slam_core::capabilities::Capability::name`]), so
    /// that a capability added later travels without a layout change; the host ignores
    /// names it does not know.
    pub capabilities: RVec<Tuple2<RString, bool>>,
}

fn kind_code(k: ParamKind) -> u8 {
    match k {
        ParamKind::Float => 0,
        ParamKind::Int => 1,
        ParamKind::Bool => 2,
        ParamKind::Str => 3,
    }
}

fn kind_from_code(c: u8) -> Option<ParamKind> {
    Some(match c {
        0 => ParamKind::Float,
        1 => ParamKind::Int,
        2 => ParamKind::Bool,
        3 => ParamKind::Str,
        _ => return None,
    })
}

impl From<&PluginInfo> for PluginInfoAbi {
    fn from(i: &PluginInfo) -> Self {
        PluginInfoAbi {
            kind: i.kind,
            name: i.name.as_str().into(),
            version: i.version.as_str().into(),
            summary: i.summary.as_str().into(),
            params: i
                .params
                .iter()
                .map(|p| {
                    let mut t = slam_core::params::ParamValues::default();
                    t.0.insert("v".into(), p.default.clone());
                    ParamSpecAbi {
                        name: p.name.as_str().into(),
                        kind: kind_code(p.kind),
                        default_toml: t.to_toml_string().into(),
                        min: p.min.into(),
                        max: p.max.into(),
                        choices: p
                            .choices
                            .iter()
                            .map(|c| RString::from(c.as_str()))
                            .collect(),
                        doc: p.doc.as_str().into(),
                    }
                })
                .collect(),
            capabilities: i
                .capabilities
                .declared()
                .iter()
                .map(|&(c, v)| Tuple2(RString::from(c.name()), v))
                .collect(),
        }
    }
}

impl TryFrom<&PluginInfoAbi> for PluginInfo {
    type Error = String;

    fn try_from(i: &PluginInfoAbi) -> Result<Self, String> {
        let mut params = Vec::new();
        for p in i.params.iter() {
            let kind = kind_from_code(p.kind)
                .ok_or_else(|| format!("parameter `{}` has unknown kind {}", p.name, p.kind))?;
            let table: toml::Table = p
                .default_toml
                .parse()
                .map_err(|e| format!("parameter `{}` has an unreadable default: {e}", p.name))?;
            let v = table
                .get("v")
                .ok_or_else(|| format!("parameter `{}` has no default", p.name))?;
            let default: ParamValue = ParamValue::from_toml(v, kind)
                .map_err(|e| format!("parameter `{}`: {e}", p.name))?;
            params.push(ParamSpec {
                name: p.name.to_string(),
                kind,
                default,
                min: p.min.into(),
                max: p.max.into(),
                choices: p.choices.iter().map(|c| c.to_string()).collect(),
                doc: p.doc.to_string(),
            });
        }
        Ok(PluginInfo {
            kind: i.kind,
            name: i.name.to_string(),
            version: i.version.to_string(),
            summary: i.summary.to_string(),
            params,
            capabilities: Capabilities::new(
                &i.capabilities
                    .iter()
                    .filter_map(|t| Capability::from_name(t.0.as_str()).map(|c| (c, t.1)))
                    .collect::<Vec<_>>(),
            ),
        })
    }
}
