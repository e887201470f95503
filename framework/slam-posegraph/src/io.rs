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
//!
//! Refused, with the line: a line with more or fewer fields than its tag has, a field that is
//! not wholly a number (or id), a non-finite number, a coordinate or measured translation
//! beyond [`MAX_COORDINATE`] or angle beyond [`MAX_ANGLE`], an information entry beyond
//! [`MAX_INFORMATION`], an information matrix that is not symmetric positive definite, an
//! edge from a node to itself, and (in a file with vertex lines) an edge to a vertex the file
//! does not define.

use std::fmt::Write as _;
use std::path::Path;

use slam_core::stages::{GraphEdge, PoseGraph, RobustKernel};
use slam_core::{Pose2, Result, SlamError};

/// Largest coordinate or measured translation accepted, metres (1000 km): beyond it a value
/// is a corrupt field, and squared residuals of such values overflow what the optimizers
/// and the certificate can handle.
pub const MAX_COORDINATE: f64 = 1e6;
/// Largest angle accepted, radians (unnormalised angles are fine; 1e3 rad is not a heading).
pub const MAX_ANGLE: f64 = 1e3;
/// Largest information entry accepted (the benchmark graphs reach 3e12).
pub const MAX_INFORMATION: f64 = 1e15;

/// Whether a symmetric 3×3 matrix, given by its upper triangle `xx xy xθ yy yθ θθ`, is
/// positive definite (Cholesky pivots all positive).
pub fn is_positive_definite(info: &[f64; 6]) -> bool {
    let [a, b, c, d, e, f] = *info;
    // Written so that NaN fails every test.
    if a.is_nan() || a <= 0.0 {
        return false;
    }
    let l22 = d - b * b / a;
    if l22.is_nan() || l22 <= 0.0 {
        return false;
    }
    // Schur complement of the leading 2×2 block.
    let det2 = a * d - b * b;
    let l33 = f - (c * c * d - 2.0 * b * c * e + a * e * e) / det2;
    l33 > 0.0 && l33.is_finite()
}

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
    /// The line of the last number when the text does not end with a newline: a file cut
    /// short mid-number reads as a valid shorter number there, which no reader can tell from
    /// a file written without a final newline, so callers say so rather than refuse.
    pub unterminated_line: Option<usize>,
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

/// Reads a g2o or TORO file (told apart by its tags). Errors read `FILE:LINE: what`.
pub fn read_graph(path: &Path) -> Result<GraphFile> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| SlamError::new(format!("cannot read {}: {e}", path.display())))?;
    parse_graph(&text).map_err(|e| {
        let e = e.to_string();
        let located = e
            .strip_prefix("line ")
            .and_then(|rest| rest.split_once(": "))
            .filter(|(n, _)| n.parse::<usize>().is_ok());
        SlamError::new(match located {
            Some((n, what)) => format!("{}:{n}: {what}", path.display()),
            None => format!("{}: {e}", path.display()),
        })
    })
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
    // Each with its line number, for errors found once the whole file is read.
    let mut vertices: Vec<(i64, Pose2, usize)> = Vec::new();
    let mut raw_edges: Vec<(i64, i64, Pose2, [f64; 6], usize)> = Vec::new();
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
        let expect_fields = |count: usize| -> Result<()> {
            if fields.len() != count {
                return Err(at(format!(
                    "`{tag}` has {} fields after the tag, expected {count}{}",
                    fields.len(),
                    if fields.len() < count {
                        " (truncated line?)"
                    } else {
                        ""
                    }
                )));
            }
            Ok(())
        };
        let nums = |from: usize, count: usize| -> Result<Vec<f64>> {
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
        let pose = |v: &[f64], what: &str| -> Result<Pose2> {
            if v[0].abs() > MAX_COORDINATE || v[1].abs() > MAX_COORDINATE {
                return Err(at(format!(
                    "{what} translation ({:e}, {:e}) beyond ±{MAX_COORDINATE:e} m",
                    v[0], v[1]
                )));
            }
            if v[2].abs() > MAX_ANGLE {
                return Err(at(format!(
                    "{what} angle {:e} beyond ±{MAX_ANGLE:e} rad",
                    v[2]
                )));
            }
            Ok(Pose2::new(v[0], v[1], v[2]))
        };
        match tag {
            "VERTEX_SE2" | "VERTEX2" => {
                expect_fields(4)?;
                let v = nums(1, 3)?;
                vertices.push((id(fields[0])?, pose(&v, "vertex")?, lineno + 1));
            }
            "EDGE_SE2" | "EDGE2" => {
                expect_fields(11)?;
                let v = nums(2, 9)?;
                let (i, j) = (id(fields[0])?, id(fields[1])?);
                if i == j {
                    return Err(at(format!("edge from vertex {i} to itself")));
                }
                let z = pose(&v, "measured")?;
                if let Some(x) = v[3..].iter().find(|x| x.abs() > MAX_INFORMATION) {
                    return Err(at(format!(
                        "information entry {x:e} beyond ±{MAX_INFORMATION:e}"
                    )));
                }
                let info = if tag == "EDGE_SE2" {
                    [v[3], v[4], v[5], v[6], v[7], v[8]]
                } else {
                    // I11 I12 I22 I33 I13 I23 → xx xy xθ yy yθ θθ, then into g2o's frame.
                    toro_to_g2o_information([v[3], v[4], v[7], v[5], v[8], v[6]], z.theta)
                };
                if !is_positive_definite(&info) {
                    return Err(at(format!(
                        "the information matrix {:?} is not positive definite",
                        &v[3..]
                    )));
                }
                raw_edges.push((i, j, z, info, lineno + 1));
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
    // A file that gives vertices must give all of them: an edge to an undefined one is a typo
    // or a lost line, and would otherwise be optimised from the identity pose.
    if !vertices.is_empty() {
        let mut defined: Vec<i64> = vertices.iter().map(|v| v.0).collect();
        defined.sort_unstable();
        for &(i, j, _, _, line) in &raw_edges {
            if let Some(u) = [i, j]
                .into_iter()
                .find(|v| defined.binary_search(v).is_err())
            {
                return Err(SlamError::new(format!(
                    "line {line}: edge {i}→{j} refers to vertex {u}, which the file does not define"
                )));
            }
        }
    }
    let index = |id: i64| ids.binary_search(&id).expect("collected above") as u32;
    let mut poses = vec![Pose2::IDENTITY; ids.len()];
    let mut seen = vec![false; ids.len()];
    for (id, p, line) in &vertices {
        let i = index(*id) as usize;
        if seen[i] {
            return Err(SlamError::new(format!(
                "line {line}: vertex {id} is defined twice"
            )));
        }
        seen[i] = true;
        poses[i] = *p;
    }
    let has_vertices = seen.iter().all(|&s| s);
    let edges = raw_edges
        .iter()
        .map(|&(i, j, measurement, information, _)| GraphEdge {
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
        unterminated_line: (!text.is_empty() && !text.ends_with('\n'))
            .then(|| text.lines().count()),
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

#[cfg(test)]
mod tests {
    use super::*;

    const GRAPH: &str = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n";

    #[test]
    fn a_file_without_a_final_newline_names_the_line_whose_last_number_may_be_cut() {
        assert_eq!(parse_graph(GRAPH).unwrap().unterminated_line, None);
        // Cut inside the last number: "1" of the θθ information still parses.
        let cut = &GRAPH[..GRAPH.len() - 1];
        let f = parse_graph(cut).unwrap();
        assert_eq!(f.unterminated_line, Some(3));
        assert_eq!(f.graph.edges.len(), 1);
    }
}
