//! `example_gated_fusion`: the matcher's pose unless it jumped implausibly far.

use slam_core::stages::{Fused, Fusion, MatchResult};
use slam_core::{Pose2, Result, normalize_angle, params};

params! {
    /// Parameters of the gated fusion.
    pub struct GatedFusionParams {
        /// A correction longer than this is taken for a wrong match, metres.
        max_jump: f64 = 0.3, range(0.0, 100.0);
        /// A heading correction larger than this is taken for a wrong match, radians.
        max_turn: f64 = 0.3, range(0.0, 10.0);
        /// Insertion quality of a scan mapped at a rejected match's prediction.
        rejected_quality: f64 = 0.2, range(0.0, 1.0);
    }
}

/// The `example_gated_fusion` fusion.
pub struct GatedFusion {
    p: GatedFusionParams,
}

impl GatedFusion {
    pub fn new(p: GatedFusionParams) -> Self {
        GatedFusion { p }
    }
}

impl Fusion for GatedFusion {
    fn fuse(&self, prediction: &Pose2, matched: Option<&MatchResult>) -> Result<Fused> {
        let Some(m) = matched else {
            return Ok(Fused {
                pose: *prediction,
                quality: 1.0,
            });
        };
        let d = prediction.between(&m.pose);
        let plausible = m.pose.is_finite()
            && d.x.hypot(d.y) <= self.p.max_jump
            && normalize_angle(d.theta).abs() <= self.p.max_turn;
        Ok(if plausible {
            Fused {
                pose: m.pose,
                quality: 1.0,
            }
        } else {
            Fused {
                pose: *prediction,
                quality: self.p.rejected_quality as f32,
            }
        })
    }
}
