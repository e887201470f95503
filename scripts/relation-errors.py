#!/usr/bin/env python3
"""Where along a log a trajectory goes wrong, from the relations of Kümmerle et al. 2009.

  relation-errors.py TRAJ.tum LOG.relations [--worst N] [--block S] [--laser-offset X]
      Short relations (|t2 - t1| < 5 s): mean / median errors and the N worst by rotation.
      Long relations (loop closures, |t2 - t1| > 30 s): mean errors grouped by the S-second
      blocks of t1 and t2 (seconds from the first pose), so that two parts of a log that are
      rotated against each other show up as the blocks with a large rotation error.
      --laser-offset X moves each pose X metres forward first, to the laser (FR079: 0.04),
      as `slam eval` does from the run's `run.json` (docs/evaluation.md).

  relation-errors.py --odom-lag CARMEN.log[.gz] LOG.relations
      Error of the log's odometry, interpolated at each relation's stamps shifted by tau,
      over the short relations, for tau from -0.6 to 0.6 s: a minimum away from 0 means the
      laser stamps and the odometry stamps are offset.

Errors are those of the Freiburg relations metric per relation: |t_est - t_gt| (m) and
|angle(r_est - r_gt)| (rad), with the estimate's relative motion in the frame of the first pose.
"""

import bisect
import gzip
import math
import statistics
import sys
from collections import defaultdict


def wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


def relative(a, b):
    dx, dy = b[0] - a[0], b[1] - a[1]
    c, s = math.cos(a[2]), math.sin(a[2])
    return (c * dx + s * dy, -s * dx + c * dy, wrap(b[2] - a[2]))


def load_relations(path):
    out = []
    for line in open(path):
        if line.startswith("#") or not line.strip():
            continue
        f = line.split()
        out.append((float(f[0]), float(f[1]), float(f[2]), float(f[3]), float(f[7])))
    return out


def errors(pose_at, relations):
    rows = []
    for t1, t2, gx, gy, gt in relations:
        a, b = pose_at(t1), pose_at(t2)
        if a is None or b is None:
            continue
        ex, ey, et = relative(a, b)
        rows.append((t1, t2, math.hypot(ex - gx, ey - gy), abs(wrap(et - gt))))
    return rows


def load_tum(path, forward=0.0):
    poses = []
    for line in open(path):
        if line.startswith("#") or not line.strip():
            continue
        f = line.split()
        qz, qw = float(f[6]), float(f[7])
        th = 2 * math.atan2(qz, qw)
        x = float(f[1]) + forward * math.cos(th)
        y = float(f[2]) + forward * math.sin(th)
        poses.append((float(f[0]), x, y, th))
    poses.sort()
    stamps = [p[0] for p in poses]

    def at(t):
        i = bisect.bisect_left(stamps, t - 1e-5)
        if i < len(stamps) and abs(stamps[i] - t) < 1e-4:
            return poses[i][1:]
        return None

    return poses, at


def summary(name, rows):
    if not rows:
        print(f"{name}: none")
        return
    tr = [r[2] for r in rows]
    rot = [r[3] for r in rows]
    print(
        f"{name}: {len(rows)}, transl mean {statistics.mean(tr):.4f} median "
        f"{statistics.median(tr):.4f} m, rot mean {statistics.mean(rot):.4f} median "
        f"{statistics.median(rot):.4f} rad"
    )


def trajectory_report(traj, rel, worst, block, forward):
    poses, at = load_tum(traj, forward)
    t0 = poses[0][0]
    rows = errors(at, load_relations(rel))
    summary("all relations", rows)
    short = [r for r in rows if abs(r[1] - r[0]) < 5]
    summary("short relations (< 5 s)", short)
    print(f"worst {worst} short relations by rotation (t1, t2 in s from the first pose):")
    for t1, t2, et, er in sorted(short, key=lambda r: -r[3])[:worst]:
        print(f"  {t1 - t0:8.1f} {t2 - t0:8.1f}  rot {er:.3f} rad  transl {et:.3f} m")
    long = [r for r in rows if abs(r[1] - r[0]) > 30]
    groups = defaultdict(list)
    for r in long:
        groups[(int((r[0] - t0) // block * block), int((r[1] - t0) // block * block))].append(r)
    print(f"long relations (> 30 s) by {block:g} s blocks of t1, t2: count, mean transl, mean rot")
    for k in sorted(groups):
        g = groups[k]
        print(
            f"  [{k[0]:5d}, {k[1]:5d}] {len(g):3d}  {statistics.mean(r[2] for r in g):7.3f} m"
            f"  {statistics.mean(r[3] for r in g):.3f} rad"
        )


def odometry_lag(log, rel):
    opener = gzip.open if log.endswith(".gz") else open
    odo = []
    with opener(log, "rt") as f:
        for line in f:
            p = line.split()
            if p and p[0] == "ODOM":
                odo.append((float(p[7]), float(p[1]), float(p[2]), float(p[3])))
    odo.sort()
    stamps = [o[0] for o in odo]

    def at(t):
        i = bisect.bisect_left(stamps, t)
        if i <= 0 or i >= len(stamps):
            return None
        a, b = odo[i - 1], odo[i]
        u = (t - a[0]) / (b[0] - a[0]) if b[0] > a[0] else 0.0
        return (a[1] + u * (b[1] - a[1]), a[2] + u * (b[2] - a[2]), a[3] + u * wrap(b[3] - a[3]))

    short = [r for r in load_relations(rel) if abs(r[1] - r[0]) < 5]
    for tau in [-0.6, -0.4, -0.3, -0.2, -0.15, -0.1, -0.05, 0.0, 0.1, 0.2, 0.4, 0.6]:
        shifted = [(t1 + tau, t2 + tau, gx, gy, gt) for t1, t2, gx, gy, gt in short]
        summary(f"odometry at stamp {tau:+.2f} s", errors(at, shifted))


def main(argv):
    if len(argv) >= 3 and argv[0] == "--odom-lag":
        odometry_lag(argv[1], argv[2])
        return 0
    if len(argv) < 2:
        print(__doc__)
        return 2
    worst, block, forward = 10, 50.0, 0.0
    rest = argv[2:]
    while rest:
        if rest[0] == "--worst" and len(rest) > 1:
            worst, rest = int(rest[1]), rest[2:]
        elif rest[0] == "--block" and len(rest) > 1:
            block, rest = float(rest[1]), rest[2:]
        elif rest[0] == "--laser-offset" and len(rest) > 1:
            forward, rest = float(rest[1]), rest[2:]
        else:
            print(f"unknown argument {rest[0]}", file=sys.stderr)
            return 2
    trajectory_report(argv[0], argv[1], worst, block, forward)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
