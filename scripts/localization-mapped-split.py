#!/usr/bin/env python3
"""Relations error of localization runs inside and outside the first half's map
(docs/localization.md).

Reads an OUT_DIR of scripts/localization-halves.py. A second-half relation counts as inside
the map when both of its poses, on the full-log run's trajectory, lie within RADIUS metres of
a pose the full run had before the split (the first half's path, in the same frame); the
others pass ground the first half never drove. Prints, per run directory given (relative to
OUT_DIR), the Freiburg translational and rotational errors of each class (at the laser, with
the offset run.json records).

usage: scripts/localization-mapped-split.py OUT_DIR RADIUS RUN...
"""
import bisect
import importlib.util
import json
import math
import os
import statistics
import sys

import halves

here = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("relerr", os.path.join(here, "relation-errors.py"))
relerr = importlib.util.module_from_spec(spec)
spec.loader.exec_module(relerr)

out, radius, runs = sys.argv[1], float(sys.argv[2]), sys.argv[3:]


def offset(d):
    with open(os.path.join(out, d, "run.json")) as f:
        return json.load(f)["input"]["laser_offset"]["x"]


t0 = halves.first_scan_stamp(out)
rels = relerr.load_relations(os.path.join(out, "second-half.relations"))
cut = min(min(r[0], r[1]) for r in rels)
full, full_at = relerr.load_tum(os.path.join(out, "full", "trajectory.tum"))
first = [p for p in full if p[0] < cut]
# A coarse grid of the first half's positions: nearest-neighbour within RADIUS.
cells = {}
for _, x, y, _ in first:
    cells.setdefault((math.floor(x / radius), math.floor(y / radius)), []).append((x, y))


def mapped(t):
    p = full_at(t)
    if p is None:
        return False
    cx, cy = math.floor(p[0] / radius), math.floor(p[1] / radius)
    return any(math.hypot(p[0] - x, p[1] - y) <= radius
               for i in (-1, 0, 1) for j in (-1, 0, 1) for x, y in cells.get((cx + i, cy + j), []))


inside = [r for r in rels if mapped(r[0]) and mapped(r[1])]
outside = [r for r in rels if r not in inside]
print(f"{len(inside)} relations inside the first half's map (both poses within {radius} m of "
      f"its path), {len(outside)} outside")
for d in runs:
    _, at = relerr.load_tum(os.path.join(out, d, "trajectory.tum"), offset(d))
    row = [d]
    for group in (inside, outside):
        e = relerr.errors(at, group)
        if e:
            row.append(f"{statistics.mean(r[2] for r in e):.4f} m, "
                       f"{math.degrees(statistics.mean(r[3] for r in e)):.3f}° ({len(e)})")
        else:
            row.append("–")
    print(" | ".join(row))
