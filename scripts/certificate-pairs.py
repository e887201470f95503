#!/usr/bin/env python3
"""Paired runs of two `slam` builds on the SE-Sync benchmark files (docs/pose-graphs.md):
the certificate's verdict on converged optima and on the issue-27 cases it must refuse, and
the wall time of `sparse_pose_adjustment` and `riemannian_staircase` (init + solve + certificate).

Usage: scripts/certificate-pairs.py BEFORE_SLAM AFTER_SLAM   (data from SLAM_DATA_DIR)
Each case runs BEFORE then AFTER, one process each, so both see the same machine load."""
import json, os, subprocess, sys

before, after = sys.argv[1], sys.argv[2]
data = os.environ.get("SLAM_DATA_DIR", os.path.join(os.path.dirname(__file__), "../../shared/datasets"))
d = os.path.join(data, "posegraphs/se-sync")


def run(slam, file, *args):
    out = subprocess.run([slam, "optimize", os.path.join(d, file), "--json", *args],
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out)


def verdict(js):
    c = js["certificate"]
    if c is None:
        return "–"
    word = "yes" if c["certified"] else "NO"
    bound = c.get("suboptimality_bound")
    extra = f", F−F* ≤ {bound:.1e}" if bound is not None and bound != float("inf") and c["certified"] else ""
    return f'{word} (gap {c["gap"]:.1e}, λmin {c["lambda_min"]:.1e}{extra})'


files = ["CSAIL.g2o", "intel.g2o", "manhattan.g2o", "city10000.g2o", "ais2klinik.g2o",
         "kitti_00.g2o", "kitti_02.g2o", "kitti_05.g2o", "kitti_06.g2o", "kitti_07.g2o", "kitti_09.g2o"]
print("| case | F | before: certified | after: certified | after: reason |")
print("|---|---|---|---|---|")
refusals = [("kitti_00.g2o", ["--set", "max_iterations=2"], "kitti_00, 2 iterations"),
            ("kitti_02.g2o", ["--set", "max_iterations=6"], "kitti_02, 6 iterations"),
            ("kitti_00.g2o", ["--objective", "g2o"], "kitti_00, --objective g2o"),
            ("kitti_06.g2o", ["--objective", "g2o"], "kitti_06, --objective g2o"),
            ("kitti_07.g2o", ["--objective", "g2o"], "kitti_07, --objective g2o")]
for file, args, name in refusals:
    b, a = run(before, file, *args), run(after, file, *args)
    reason = (a["certificate"].get("reason") or "").split(":")[0]
    print(f'| {name} | {a["F"]:.6g} | {verdict(b)} | {verdict(a)} | {reason} |')
print()
print("| dataset | F* (after) | before: certified, time (s) | after: certified, time (s) | riemannian_staircase: F, certified, time (s) |")
print("|---|---|---|---|---|")
for file in files:
    b = run(before, file)
    a = run(after, file)
    s = run(after, file, "--optimizer", "riemannian_staircase")
    print(f'| {file[:-4]} | {a["F"]:.6g} | {verdict(b)}, {b["seconds"]["total"]:.2f} | '
          f'{verdict(a)}, {a["seconds"]["total"]:.2f} (certificate {a["seconds"]["certify"]:.2f}) | '
          f'{s["F"]:.6g}, {"yes" if s["certificate"]["certified"] else "NO"}, {s["seconds"]["total"]:.2f} |')
