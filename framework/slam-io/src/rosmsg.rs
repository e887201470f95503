//! Decoding of the three ROS message types the readers need, in both wire formats:
//! ROS1 serialization (little-endian, packed) and ROS2 CDR (4-byte encapsulation header,
//! primitives aligned to their size relative to the payload start).
//!
//! Written by hand rather than with serde: the message layouts are tiny and fixed, and a
//! hand-written reader can bound every length against the bytes actually present, so corrupt
//! data yields an error message instead of a huge allocation or a panic.

use crate::LaserScan;
use slam_core::Pose2;

/// Serialization of a message. For CDR the byte order is taken from each message's own
/// encapsulation header when it is read; callers pass `little: true` (what ROS 2 writes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Wire {
    Ros1,
    Cdr { little: bool },
}

/// A bounds-checked cursor over one serialized message.
pub(crate) struct MsgReader<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Where CDR alignment is measured from (just after the encapsulation header).
    origin: usize,
    wire: Wire,
}

impl<'a> MsgReader<'a> {
    pub fn ros1(buf: &'a [u8]) -> Self {
        MsgReader {
            buf,
            pos: 0,
            origin: 0,
            wire: Wire::Ros1,
        }
    }

    pub fn cdr(buf: &'a [u8]) -> Result<Self, String> {
        if buf.len() < 4 {
            return Err(format!(
                "CDR message of {} bytes has no encapsulation header",
                buf.len()
            ));
        }
        // Representation identifier: 0x0000 CDR_BE, 0x0001 CDR_LE. ROS 2 writes CDR_LE.
        let little = match (buf[0], buf[1]) {
            (0, 0) => false,
            (0, 1) => true,
            (a, b) => return Err(format!("unsupported CDR encapsulation 0x{a:02x}{b:02x}")),
        };
        Ok(MsgReader {
            buf,
            pos: 4,
            origin: 4,
            wire: Wire::Cdr { little },
        })
    }

    fn align(&mut self, n: usize) -> Result<(), String> {
        if let Wire::Cdr { .. } = self.wire {
            let rel = self.pos - self.origin;
            let pad = (n - rel % n) % n;
            self.take(pad)?;
        }
        Ok(())
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| {
                format!(
                    "message truncated: needs {n} more bytes at offset {} but has {}",
                    self.pos,
                    self.buf.len()
                )
            })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], String> {
        self.align(N)?;
        let s = self.take(N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        if let Wire::Cdr { little: false } = self.wire {
            a.reverse();
        }
        Ok(a)
    }

    pub fn u32(&mut self) -> Result<u32, String> {
        self.array::<4>().map(u32::from_le_bytes)
    }

    pub fn i32(&mut self) -> Result<i32, String> {
        self.array::<4>().map(i32::from_le_bytes)
    }

    pub fn f32(&mut self) -> Result<f32, String> {
        self.array::<4>().map(f32::from_le_bytes)
    }

    pub fn f64(&mut self) -> Result<f64, String> {
        self.array::<8>().map(f64::from_le_bytes)
    }

    pub fn string(&mut self) -> Result<String, String> {
        let len = self.u32()? as usize;
        let bytes = self.take(len)?;
        // CDR strings count and carry a terminating NUL; ROS1 strings do not.
        let bytes = match self.wire {
            Wire::Cdr { .. } => bytes.strip_suffix(&[0]).unwrap_or(bytes),
            Wire::Ros1 => bytes,
        };
        Ok(String::from_utf8_lossy(bytes).into_owned())
    }

    pub fn f32_seq(&mut self) -> Result<Vec<f32>, String> {
        let n = self.u32()? as usize;
        // Bound the count by the bytes present before allocating.
        let bytes = self.take(n.checked_mul(4).ok_or("sequence length overflows")?)?;
        let little = !matches!(self.wire, Wire::Cdr { little: false });
        Ok(bytes
            .chunks_exact(4)
            .map(|c| {
                let a = [c[0], c[1], c[2], c[3]];
                if little {
                    f32::from_le_bytes(a)
                } else {
                    f32::from_be_bytes(a)
                }
            })
            .collect())
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// `std_msgs/Header` as recorded: (seq (ROS1 only), sec, nanosec, frame_id as written).
    pub fn header_raw(&mut self) -> Result<(Option<u32>, i64, u32, String), String> {
        let (seq, sec) = match self.wire {
            Wire::Ros1 => (Some(self.u32()?), i64::from(self.u32()?)),
            Wire::Cdr { .. } => (None, i64::from(self.i32()?)),
        };
        let nsec = self.u32()?;
        Ok((seq, sec, nsec, self.string()?))
    }

    /// `std_msgs/Header` → (stamp in seconds, frame_id, seq). ROS1 has a `seq` and an
    /// unsigned `sec`; ROS2 (`builtin_interfaces/Time`) has no `seq` and a signed `sec`.
    pub fn header(&mut self) -> Result<(f64, String, Option<u32>), String> {
        let (seq, sec, nsec) = match self.wire {
            Wire::Ros1 => {
                let seq = self.u32()?;
                (Some(seq), f64::from(self.u32()?), self.u32()?)
            }
            Wire::Cdr { .. } => (None, f64::from(self.i32()?), self.u32()?),
        };
        let frame = self.string()?;
        Ok((sec + f64::from(nsec) * 1e-9, frame, seq))
    }

    /// `geometry_msgs/Pose` or `Transform` (translation + quaternion) projected to the plane.
    pub fn pose3_as_pose2(&mut self) -> Result<Pose2, String> {
        let x = self.f64()?;
        let y = self.f64()?;
        let _z = self.f64()?;
        let qx = self.f64()?;
        let qy = self.f64()?;
        let qz = self.f64()?;
        let qw = self.f64()?;
        Ok(Pose2::new(x, y, yaw_from_quaternion(qx, qy, qz, qw)))
    }
}

/// Heading (rotation about z) of a quaternion. This form is invariant to the quaternion's
/// scale, so slightly unnormalised quaternions written by converters give the right yaw.
pub fn yaw_from_quaternion(qx: f64, qy: f64, qz: f64, qw: f64) -> f64 {
    (2.0 * (qw * qz + qx * qy)).atan2(qw * qw + qx * qx - qy * qy - qz * qz)
}

/// Strips the leading '/' of tf1-era frame names so `/laser` and `laser` are one frame.
pub(crate) fn frame_name(s: &str) -> String {
    s.trim_start_matches('/').to_string()
}

#[derive(Clone)]
pub(crate) struct ScanMsg {
    pub frame_id: String,
    /// ROS1 `header.seq`: the order the publisher sent the messages in.
    pub seq: Option<u32>,
    pub scan: LaserScan,
}

#[derive(Clone)]
pub(crate) struct OdomMsg {
    pub stamp: f64,
    /// ROS1 `header.seq`.
    pub seq: Option<u32>,
    pub frame_id: String,
    pub child_frame_id: String,
    pub pose: Pose2,
    /// `twist.twist.linear.x`.
    pub speed: f64,
}

#[derive(Clone)]
pub(crate) struct TfMsg {
    pub stamp: f64,
    pub parent: String,
    pub child: String,
    /// Pose of `child` in `parent`.
    pub pose: Pose2,
}

/// `sensor_msgs/LaserScan`. Intensities are not read: they are unused, and a recorder that
/// truncated them should not cost the ranges.
pub(crate) fn decode_scan(r: &mut MsgReader<'_>) -> Result<ScanMsg, String> {
    let (stamp, frame, seq) = r.header()?;
    let angle_min = r.f32()?;
    let _angle_max = r.f32()?;
    let angle_increment = r.f32()?;
    let _time_increment = r.f32()?;
    let _scan_time = r.f32()?;
    let range_min = r.f32()?;
    let range_max = r.f32()?;
    let ranges = r.f32_seq()?;
    Ok(ScanMsg {
        frame_id: frame_name(&frame),
        seq,
        scan: LaserScan {
            stamp,
            acquired: stamp,
            angle_min: f64::from(angle_min),
            angle_increment: f64::from(angle_increment),
            range_min,
            range_max,
            ranges,
        },
    })
}

/// `nav_msgs/Odometry`: header, child_frame_id, pose.pose, and twist.twist.linear.x (the
/// covariances are not needed).
pub(crate) fn decode_odom(r: &mut MsgReader<'_>) -> Result<OdomMsg, String> {
    let (stamp, frame, seq) = r.header()?;
    let child = r.string()?;
    let pose = r.pose3_as_pose2()?;
    for _ in 0..36 {
        r.f64()?; // pose covariance
    }
    let speed = r.f64()?;
    Ok(OdomMsg {
        stamp,
        seq,
        frame_id: frame_name(&frame),
        child_frame_id: frame_name(&child),
        pose,
        speed,
    })
}

/// `tf2_msgs/TFMessage`: a sequence of `geometry_msgs/TransformStamped`.
pub(crate) fn decode_tf(r: &mut MsgReader<'_>) -> Result<Vec<TfMsg>, String> {
    let n = r.u32()? as usize;
    let mut out = Vec::with_capacity(n.min(64));
    for _ in 0..n {
        let (stamp, parent, _) = r.header()?;
        let child = r.string()?;
        let pose = r.pose3_as_pose2()?;
        out.push(TfMsg {
            stamp,
            parent: frame_name(&parent),
            child: frame_name(&child),
            pose,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_of_rotation_about_z() {
        let t: f64 = 2.5;
        let y = yaw_from_quaternion(0.0, 0.0, (t / 2.0).sin(), (t / 2.0).cos());
        assert!((y - t).abs() < 1e-12);
        // Scale invariance.
        let y2 = yaw_from_quaternion(0.0, 0.0, 3.0 * (t / 2.0).sin(), 3.0 * (t / 2.0).cos());
        assert!((y2 - t).abs() < 1e-12);
    }

    #[test]
    fn cdr_alignment_and_nul_terminated_strings() {
        // Header {sec=5, nanosec=500_000_000, frame_id="ab"} then an f64 aligned to 8.
        let mut b = vec![0u8, 1, 0, 0];
        b.extend(5i32.to_le_bytes());
        b.extend(500_000_000u32.to_le_bytes());
        b.extend(3u32.to_le_bytes());
        b.extend(b"ab\0");
        // payload offset is now 15 → pad to 16
        b.push(0);
        b.extend(1.25f64.to_le_bytes());
        let mut r = MsgReader::cdr(&b).unwrap();
        let (stamp, frame, _) = r.header().unwrap();
        assert_eq!(stamp, 5.5);
        assert_eq!(frame, "ab");
        assert_eq!(r.f64().unwrap(), 1.25);
        assert!(r.u32().is_err());
    }

    #[test]
    fn huge_sequence_length_is_an_error_not_an_allocation() {
        let mut b = Vec::new();
        b.extend(u32::MAX.to_le_bytes());
        let mut r = MsgReader::ros1(&b);
        assert!(r.f32_seq().unwrap_err().contains("truncated"));
    }
}
