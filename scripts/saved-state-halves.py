#!/usr/bin/env python3
"""Continued mapping against a full-log run (docs/saved-state.md).

For one pipeline and log: map the first half (by time) and save the state, continue with the
second half, and run the whole log; then evaluate both the continued run and the full run on
the relations whose two stamps fall in the second half, with the relations metric (Freiburg
variant, at the laser, as `slam run --relations` does). Prints one Markdown table row.

usage: scripts/saved-state-halves.py PIPELINE LOG RELATIONS HALF_SECONDS OUT_DIR
"""
import json
import os
import subprocess
import sys

from halves import second_half_relations

pipeline, log, relations, half, out = sys.argv[1:6]
slam = os.environ.get("SLAM", "target/release/slam")
os.makedirs(out, exist_ok=True)


def run(name, *extra):
    d = os.path.join(out, name)
    subprocess.run([slam, "run", pipeline, "--input", log, "--seed", "1", "--quiet",
                    "--out", d, *extra], check=True)
    with open(os.path.join(d, "run.json")) as f:
        return json.load(f)


_, kept = second_half_relations(slam, log, relations, half, out)

state = os.path.join(out, "first.state")
first = run("first", "--time-window", f"..{half}", "--save-state", state)
second = run("second", "--time-window", f"{half}..", "--continue", state,
             "--relations", kept, "--save-state", os.path.join(out, "union.state"))
full = run("full", "--relations", kept)


def rel(j):
    r = j["evaluation"]["relations_freiburg"]
    return r["translation_abs"]["mean"], r["rotation_abs"]["mean"], r["n_used"]


(ct, cr, cn), (ft, fr, fn) = rel(second), rel(full)
print(f"| {os.path.basename(pipeline)} | {os.path.basename(log)} | {half} s | {fn} / {cn} | "
      f"{ft:.4f} m, {fr:.3f}° | {ct:.4f} m, {cr:.3f}° | {ct / ft:.2f} | "
      f"{os.path.getsize(state) / 2**20:.1f} MiB |")
