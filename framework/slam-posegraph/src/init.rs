//! Initial guesses: chordal relaxation and odometry composition.
//!
//! Chordal initialisation (Carlone et al., ICRA 2015; SE-Sync's `chordal_initialization`):
//! estimate rotations linearly by relaxing Rᵢ ∈ SO(2) to [[c, −s], [s, c]] with free (c, s),
//! minimising `Σ κ‖Rⱼ − RᵢR̃ᵢⱼ‖²_F` (linear in (c, s); rotation of node 0 fixed), project each
//! (c, s) back onto the circle, then solve the translations of `Σ τ‖tⱼ − tᵢ − Rᵢt̃ᵢⱼ‖²` with
//! those rotations (t₀ = 0 ... or its current value). Weights κ, τ as SE-Sync's objective.

use std::collections::VecDeque;

use crate::lsq::{Term, solve_2d};
use crate::sesync::kappa_tau;
use slam_core::stages::GraphEdge;
use slam_core::{Pose2, Result, SlamError};

/// Chordal initialisation of `n` nodes, node `anchor` held at `anchor_pose`.
pub fn chordal(
    n: usize,
    edges: &[GraphEdge],
    anchor: usize,
    anchor_pose: Pose2,
) -> Result<Vec<Pose2>> {
    check(n, edges, anchor)?;
    let id = [1.0, 0.0, 0.0, 1.0];
    // Rotations: rⱼ − R(θ̃)rᵢ = 0, r = (cos θ, sin θ).
    let rot_blocks: Vec<[(usize, [f64; 4]); 2]> = edges
        .iter()
        .map(|e| {
            let (s, c) = e.measurement.theta.sin_cos();
            [(e.from as usize, [-c, s, -s, -c]), (e.to as usize, id)]
        })
        .collect();
    let terms: Vec<Term<'_>> = edges
        .iter()
        .zip(&rot_blocks)
        .map(|(e, b)| Term {
            blocks: b,
            c: [0.0, 0.0],
            weight: kappa_tau(&e.information).0,
        })
        .collect();
    let mut known = vec![None; n];
    let (sa, ca) = anchor_pose.theta.sin_cos();
    known[anchor] = Some([ca, sa]);
    let r = solve_2d(&known, &terms)?;
    let theta: Vec<f64> = r.iter().map(|v| v[1].atan2(v[0])).collect();
    let t = translations(n, edges, &theta, anchor, [anchor_pose.x, anchor_pose.y])?;
    Ok((0..n)
        .map(|i| {
            Pose2::new(
                t[i][0],
                t[i][1],
                if i == anchor {
                    anchor_pose.theta
                } else {
                    theta[i]
                },
            )
        })
        .collect())
}

/// The translations minimising `Σ τ‖tⱼ − tᵢ − Rᵢt̃ᵢⱼ‖²` for the headings `theta`, node `anchor`
/// held at `anchor_xy`: the second step of [`chordal`], and the translation recovery of any
/// rotation estimate (e.g. a rounded semidefinite relaxation).
pub fn translations(
    n: usize,
    edges: &[GraphEdge],
    theta: &[f64],
    anchor: usize,
    anchor_xy: [f64; 2],
) -> Result<Vec<[f64; 2]>> {
    check(n, edges, anchor)?;
    if theta.len() != n {
        return Err(SlamError::new(format!(
            "{} headings for {n} nodes",
            theta.len()
        )));
    }
    let id = [1.0, 0.0, 0.0, 1.0];
    let neg = [-1.0, 0.0, 0.0, -1.0];
    // Translations: tⱼ − tᵢ = Rᵢt̃.
    let tr_blocks: Vec<[(usize, [f64; 4]); 2]> = edges
        .iter()
        .map(|e| [(e.from as usize, neg), (e.to as usize, id)])
        .collect();
    let terms: Vec<Term<'_>> = edges
        .iter()
        .zip(&tr_blocks)
        .map(|(e, b)| {
            let (s, c) = theta[e.from as usize].sin_cos();
            let m = e.measurement;
            Term {
                blocks: b,
                c: [c * m.x - s * m.y, s * m.x + c * m.y],
                weight: kappa_tau(&e.information).1,
            }
        })
        .collect();
    let mut known = vec![None; n];
    known[anchor] = Some(anchor_xy);
    solve_2d(&known, &terms)
}

/// Composes measurements along a breadth-first spanning tree from `anchor` (edges in file
/// order, so a sequential odometry chain is followed as recorded).
pub fn odometry(
    n: usize,
    edges: &[GraphEdge],
    anchor: usize,
    anchor_pose: Pose2,
) -> Result<Vec<Pose2>> {
    check(n, edges, anchor)?;
    let mut adj: Vec<Vec<(usize, Pose2)>> = vec![Vec::new(); n];
    for e in edges {
        adj[e.from as usize].push((e.to as usize, e.measurement));
        adj[e.to as usize].push((e.from as usize, e.measurement.inverse()));
    }
    let mut pose: Vec<Option<Pose2>> = vec![None; n];
    pose[anchor] = Some(anchor_pose);
    let mut queue = VecDeque::from([anchor]);
    // Bounded: a node is queued only when it gets its pose, so at most n times in all.
    while let Some(i) = queue.pop_front() {
        let pi = pose[i].expect("queued nodes have poses");
        for &(j, z) in &adj[i] {
            if pose[j].is_none() {
                pose[j] = Some(pi.compose(&z));
                queue.push_back(j);
            }
        }
    }
    pose.into_iter()
        .enumerate()
        .map(|(i, p)| {
            p.ok_or_else(|| SlamError::new(format!("node {i} is not connected to node {anchor}")))
        })
        .collect()
}

fn check(n: usize, edges: &[GraphEdge], anchor: usize) -> Result<()> {
    if anchor >= n {
        return Err(SlamError::new(format!(
            "anchor {anchor} is not among {n} nodes"
        )));
    }
    if let Some(e) = edges
        .iter()
        .find(|e| e.from as usize >= n || e.to as usize >= n)
    {
        return Err(SlamError::new(format!(
            "edge {}→{}: node index out of range ({n} nodes)",
            e.from, e.to
        )));
    }
    Ok(())
}
