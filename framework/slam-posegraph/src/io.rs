//! Reading and writing planar pose-graph files.
//!
//! * g2o: `VERTEX_SE2 id x y θ`, `EDGE_SE2 i j dx dy dθ I11 I12 I13 I22 I23 I33` — the
//!   information's upper triangle row by row, in the frame of g2o's error `t2v(Z⁻¹·Xᵢ⁻¹·Xⱼ)`
//!   (g2o `base_edge.h` `readInformationMatrix`, `edge_se2.h`).
//! * TORO / HOG-Man: `VERTEX2 id x y θ`, `EDGE2 i j dx dy dθ I11 I12 I22 I33 I13 I23`
//!   (TORO `posegraph2.cpp`). Its information refers to the error in the frame of pose i, which
//!   is R(θ_z) times g2o's error, so `Ω_g2o = Rᵀ Ω_toro R` with R = blkdiag(R(θ_z), 1).
//!   `EQUIV` lines are counted and ignored.
//!
//! Ids may be any integers; nodes are numbered in increasing id order. Files without vertex lines
//! (several SE-Sync files) get identity poses and `has_vertices = false`: an initialiser must
//! provide the start. Node 0 (smallest id) is the fixed gauge node.

use std::fmt::Write as _;
use std::path::Path;

use slam_core::stages::{GraphEdge, PoseGraph, RobustKernel};
use slam_core::{Pose2, Result, SlamError};

/// The file formats read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GraphFormat {
    G2o,
    Toro,
}

/// A pose graph as read from a file, information in g2o's convention.
#[derive(Clone, Debug, PartialEq)]
pub struct GraphFile {
    pub graph: PoseGraph,
    /// The file's id of each node.
    pub ids: Vec<i64>,
    /// Whether the file gave every node a pose.
    pub has_vertices: bool,
    pub format: GraphFormat,
    /// `EQUIV` lines ignored.
    pub ignored_equiv: usize,
}

/// The subgraph of the first `n` nodes and the edges between them (for size studies: a prefix of
/// a sequentially numbered graph is the graph of the first part of the run).
pub fn prefix(graph: &PoseGraph, n: usize) -> PoseGraph {
    let n = n.min(graph.poses.len());
    PoseGraph {
        poses: graph.poses[..n].to_vec(),
        fixed: graph.fixed[..n].to_vec(),
        edges: graph
            .edges
            .iter()
            .filter(|e| (e.from as usize) < n && (e.to as usize) < n)
            .cloned()
            .collect(),
    }
}

/// Reads a g2o or TORO file (told apart by its tags).
pub fn read_graph(path: &Path) -> Result<GraphFile> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| SlamError::new(format!("cannot read {}: {e}", path.display())))?;
    parse_graph(&text).map_err(|e| SlamError::new(format!("{}: {e}", path.display())))
}

/// Rotates a TORO information matrix (upper triangle in g2o order) into g2o's error frame.
pub fn toro_to_g2o_information(info: [f64; 6], theta_z: f64) -> [f64; 6] {
    let [xx, xy, xt, yy, yt, tt] = info;
    let o = [[xx, xy, xt], [xy, yy, yt], [xt, yt, tt]];
    let (s, c) = theta_z.sin_cos();
    let r = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
    // Rᵀ Ω R.
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3)
                .flat_map(|a| (0..3).map(move |b| (a, b)))
                .map(|(a, b)| r[a][i] * o[a][b] * r[b][j])
                .sum();
        }
    }
    [
        out[0][0], out[0][1], out[0][2], out[1][1], out[1][2], out[2][2],
    ]
}

/// Parses the text of a g2o or TORO file.
pub fn parse_graph(text: &str) -> Result<GraphFile> {
    let mut vertices: Vec<(i64, Pose2)> = Vec::new();
    let mut raw_edges: Vec<(i64, i64, Pose2, [f64; 6])> = Vec::new();
    let mut format: Option<GraphFormat> = None;
    let mut ignored_equiv = 0;
    for (lineno, line) in text.lines().enumerate() {
        let at = |msg: String| SlamError::new(format!("line {}: {msg}", lineno + 1));
        let mut tokens = line.split_whitespace();
        let Some(tag) = tokens.next() else { continue };
        if tag.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = tokens.collect();
        let this = match tag {
            "VERTEX_SE2" | "EDGE_SE2" | "FIX" => GraphFormat::G2o,
            "VERTEX2" | "EDGE2" | "EQUIV" => GraphFormat::Toro,
            _ => return Err(at(format!("unknown tag `{tag}`"))),
        };
        if *format.get_or_insert(this) != this {
            return Err(at(format!("`{tag}` mixes g2o and TORO formats")));
        }
        let id = |s: &str| {
            s.parse::<i64>()
                .map_err(|_| at(format!("`{s}` is not a node id")))
        };
        let nums = |from: usize, count: usize| -> Result<Vec<f64>> {
            if fields.len() < from + count {
                return Err(at(format!(
                    "`{tag}` needs {} fields, found {}",
                    from + count,
                    fields.len()
                )));
            }
            fields[from..from + count]
                .iter()
                .map(|s| {
                    s.parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| at(format!("`{s}` is not a finite number")))
                })
                .collect()
        };
        match tag {
            "VERTEX_SE2" | "VERTEX2" => {
                let v = nums(1, 3)?;
                vertices.push((id(fields[0])?, Pose2::new(v[0], v[1], v[2])));
            }
            "EDGE_SE2" | "EDGE2" => {
                let v = nums(2, 9)?;
                let (i, j) = (id(fields[0])?, id(fields[1])?);
                let z = Pose2::new(v[0], v[1], v[2]);
                let info = if tag == "EDGE_SE2" {
                    [v[3], v[4], v[5], v[6], v[7], v[8]]
                } else {
                    // I11 I12 I22 I33 I13 I23 → xx xy xθ yy yθ θθ, then into g2o's frame.
                    toro_to_g2o_information([v[3], v[4], v[7], v[5], v[8], v[6]], z.theta)
                };
                raw_edges.push((i, j, z, info));
            }
            "EQUIV" => ignored_equiv += 1,
            _ => {} // FIX: node 0 is always the gauge node.
        }
    }
    let Some(format) = format else {
        return Err(SlamError::new("no vertices or edges in the file"));
    };
    if raw_edges.is_empty() {
        return Err(SlamError::new("the graph has no edges"));
    }
    let mut ids: Vec<i64> = vertices
        .iter()
        .map(|v| v.0)
        .chain(raw_edges.iter().flat_map(|e| [e.0, e.1]))
        .collect();
    ids.sort_unstable();
    ids.dedup();
    let index = |id: i64| ids.binary_search(&id).expect("collected above") as u32;
    let mut poses = vec![Pose2::IDENTITY; ids.len()];
    let mut seen = vec![false; ids.len()];
    for (id, p) in &vertices {
        let i = index(*id) as usize;
        if seen[i] {
            return Err(SlamError::new(format!("vertex {id} is defined twice")));
        }
        seen[i] = true;
        poses[i] = *p;
    }
    let has_vertices = seen.iter().all(|&s| s);
    let edges = raw_edges
        .iter()
        .map(|&(i, j, measurement, information)| GraphEdge {
            from: index(i),
            to: index(j),
            measurement,
            information,
            robust: RobustKernel::None,
        })
        .collect();
    let mut fixed = vec![false; ids.len()];
    fixed[0] = true;
    Ok(GraphFile {
        graph: PoseGraph {
            poses,
            fixed,
            edges,
        },
        ids,
        has_vertices,
        format,
        ignored_equiv,
    })
}

/// The graph in g2o format (information in g2o's convention), with the file's ids.
pub fn g2o_text(graph: &PoseGraph, ids: &[i64]) -> String {
    let mut out = String::new();
    for (id, p) in ids.iter().zip(&graph.poses) {
        let _ = writeln!(out, "VERTEX_SE2 {id} {:?} {:?} {:?}", p.x, p.y, p.theta);
    }
    for e in &graph.edges {
        let m = e.measurement;
        let _ = write!(
            out,
            "EDGE_SE2 {} {} {:?} {:?} {:?}",
            ids[e.from as usize], ids[e.to as usize], m.x, m.y, m.theta
        );
        for v in e.information {
            let _ = write!(out, " {v:?}");
        }
        out.push('\n');
    }
    out
}

/// Writes the graph as a g2o file.
pub fn write_g2o(path: &Path, graph: &PoseGraph, ids: &[i64]) -> Result<()> {
    std::fs::write(path, g2o_text(graph, ids))
        .map_err(|e| SlamError::new(format!("cannot write {}: {e}", path.display())))
}
