#!/usr/bin/env python3
"""Global localization on a real log: unknown starts in a saved map (docs/localization.md).

Reads an OUT_DIR of scripts/localization-halves.py (its `first.state`, the first half's map,
and `first/trajectory.tum`, that run's trajectory in the map's frame). From N start times
drawn with SEED in the first half (the robot is on mapped ground there), runs `slam localize
--state` over WINDOW seconds with no initial pose, once with Cartographer's pure localization
and once with AMCL on the state's map, and compares every pose of its online trajectory (what the robot knew at that scan) with the mapping run's pose at
the same stamp. A start counts as converged after T seconds when every pose from T seconds
on is within 0.3 m and 0.2 rad of the mapping run's (the simulator test's bounds). Prints one
row per start and the counts converged within 2, 5, 10 and 20 s.

Localizing the scans that built the map is the easy case (the same readings); it measures the
global search and the lock-on, not the map's quality.

usage: scripts/global-localization-real.py OUT_DIR LOG N SEED WINDOW
"""
import importlib.util
import json
import math
import os
import random
import subprocess
import sys

import halves

here = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("relerr", os.path.join(here, "relation-errors.py"))
relerr = importlib.util.module_from_spec(spec)
spec.loader.exec_module(relerr)

out, log, n, seed, window = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
slam = os.environ.get("SLAM", "target/release/slam")
BOUNDS = (0.3, 0.2)
AFTER = (2, 5, 10, 20)

t0 = halves.first_scan_stamp(out)
ref, ref_at = relerr.load_tum(os.path.join(out, "first", "trajectory.tum"))
first_end = ref[-1][0] - t0
rng = random.Random(seed)
starts = sorted(rng.uniform(0.0, first_end - window) for _ in range(n))
methods = {"cartographer": [], "amcl": ["--pipeline", "pipelines/localize-amcl.toml"]}


def lock_time(d, start):
    """Seconds after the window's start from which every pose stays within BOUNDS; None if
    the last pose is outside them."""
    poses, _ = relerr.load_tum(os.path.join(d, "trajectory_online.tum"))
    last_bad = None
    for t, x, y, th in poses:
        r = ref_at(t)
        if r is None:
            continue
        err_xy = math.hypot(x - r[0], y - r[1])
        err_th = abs(relerr.wrap(th - r[2]))
        if err_xy > BOUNDS[0] or err_th > BOUNDS[1]:
            last_bad = t
    if last_bad is None:
        return 0.0
    if last_bad >= poses[-1][0]:
        return None
    return last_bad - (t0 + start)


locked = {m: [] for m in methods}
for k, s in enumerate(starts):
    row = [f"{s:8.1f} s"]
    for m, extra in methods.items():
        d = os.path.join(out, f"global-{m}-{k:03d}")
        if not os.path.exists(os.path.join(d, "run.json")):
            subprocess.run([slam, "localize", "--state", os.path.join(out, "first.state"), *extra,
                            "--input", log, "--time-window", f"{s:.3f}..{s + window:.3f}",
                            "--seed", "1", "--quiet", "--out", d], check=True)
        t = lock_time(d, s)
        locked[m].append(t)
        row.append(f"{m} {'never' if t is None else f'{t:.1f} s'}")
    print(" | ".join(row))

for m, ts in locked.items():
    counts = ", ".join(f"{sum(1 for t in ts if t is not None and t <= a)} within {a} s" for a in AFTER)
    print(f"{m}: of {len(ts)} starts, {counts}; {sum(1 for t in ts if t is None)} not locked at the end")
