#!/usr/bin/env python3
"""Localization in a saved first half against a full-log SLAM run (docs/localization.md).

For one log: map the first half (by time) with pipelines/cartographer.toml and save the
state; localize the second half in it with `slam localize --state` from the state's last pose,
by Cartographer's pure localization (the default for a submap-graph state) and by AMCL
(`--pipeline pipelines/localize-amcl.toml`, on the state's map); run the whole log with
cartographer.toml. All three are evaluated on the relations whose two stamps fall in the
second half (Freiburg variant, at the laser), as scripts/saved-state-halves.py does. Prints
Markdown table rows: relations, ratio to the full run, wall time and real-time factor, peak
RSS against the state file plus the map (the first half's map_scale.png).

A step whose output directory already holds run.json is not run again (STEPS=first,loc,full
chooses the steps; all by default).

usage: scripts/localization-halves.py LOG RELATIONS HALF_SECONDS OUT_DIR
"""
import json
import os
import subprocess
import sys

from halves import second_half_relations

log, relations, half, out = sys.argv[1:5]
slam = os.environ.get("SLAM", "target/release/slam")
steps = os.environ.get("STEPS", "first,loc,full").split(",")
os.makedirs(out, exist_ok=True)


def done(d):
    return os.path.exists(os.path.join(d, "run.json"))


def invoke(d, argv):
    """Runs slam unless d has run.json; returns run.json and the peak RSS (MiB, from
    /usr/bin/time, or None when the step was not run now)."""
    if not done(d):
        timing = d + ".time"
        with open(timing, "w") as t:
            subprocess.run(["/usr/bin/time", "-f", "%M", slam, *argv, "--seed", "1", "--quiet",
                            "--out", d], check=True, stderr=t)
    rss = None
    if os.path.exists(d + ".time"):
        with open(d + ".time") as t:
            lines = [l for l in t.read().split() if l.isdigit()]
            rss = int(lines[-1]) / 1024 if lines else None
    with open(os.path.join(d, "run.json")) as f:
        return json.load(f), rss


_, kept = second_half_relations(slam, log, relations, half, out)

state = os.path.join(out, "first.state")
first_dir = os.path.join(out, "first")
if "first" in steps:
    invoke(first_dir, ["run", "pipelines/cartographer.toml", "--input", log, "--time-window",
                       f"..{half}", "--save-state", state, "--map-modes", "scale"])
rows = {}
if "loc" in steps:
    for name, extra in [("loc-cartographer", []),
                        ("loc-amcl", ["--pipeline", "pipelines/localize-amcl.toml"])]:
        rows[name] = invoke(os.path.join(out, name),
                            ["localize", "--state", state, "--initial-pose", "last", *extra,
                             "--input", log, "--time-window", f"{half}..", "--relations", kept])
if "full" in steps:
    rows["full"] = invoke(os.path.join(out, "full"),
                          ["run", "pipelines/cartographer.toml", "--input", log,
                           "--relations", kept])


def rel(j):
    r = j["evaluation"]["relations_freiburg"]
    return r["translation_abs"]["mean"], r["rotation_abs"]["mean"], r["n_used"]


state_mib = os.path.getsize(state) / 2**20 if os.path.exists(state) else float("nan")
map_png = os.path.join(first_dir, "map_scale.png")
map_mib = os.path.getsize(map_png) / 2**20 if os.path.exists(map_png) else float("nan")
full_t = rel(rows["full"][0])[0] if "full" in rows else float("nan")
name = os.path.basename(log)
for key in ["loc-cartographer", "loc-amcl", "full"]:
    if key not in rows:
        continue
    j, rss = rows[key]
    t, r, n = rel(j)
    rss_s = f"{rss:.0f} MiB" if rss else "–"
    bound = f"{rss / (state_mib + map_mib):.1f}×" if rss else "–"
    print(f"| {key} | {name} | {half} s | {n} | {t:.4f} m, {r:.3f}° | {t / full_t:.2f} | "
          f"{j['wall_seconds']:.1f} s ({j['real_time_factor']:.0f}×) | {rss_s} ({bound} of "
          f"{state_mib:.1f} + {map_mib:.2f} MiB) |")
