"""What the split-by-time measurement scripts share (saved-state-halves.py,
localization-halves.py): where a log's halves meet, and the relations of its second half.

Time windows (`slam run --time-window`) count from the log's first scan stamp, which a
one-scan odometry run prints as the first pose of its trajectory.
"""
import os
import subprocess


def first_scan_stamp(out):
    """The log's first scan stamp, from the probe run in OUT (second_half_relations makes it)."""
    with open(os.path.join(out, "probe", "trajectory.tum")) as f:
        return float(next(l for l in f if not l.startswith("#")).split()[0])


def second_half_relations(slam, log, relations, half, out):
    """Writes OUT/second-half.relations: the relations whose two stamps are at least HALF
    seconds after the log's first scan. Returns (absolute stamp of the cut, that file). The
    probe run is reused when OUT/probe already holds its run.json."""
    probe = os.path.join(out, "probe")
    if not os.path.exists(os.path.join(probe, "run.json")):
        subprocess.run([slam, "run", "pipelines/odometry.toml", "--input", log, "--quiet",
                        "--max-scans", "1", "--out", probe], check=True)
    cut = first_scan_stamp(out) + float(half)
    kept = os.path.join(out, "second-half.relations")
    with open(relations) as f, open(kept, "w") as g:
        for line in f:
            v = line.split()
            if len(v) >= 2 and not line.lstrip().startswith("#") and float(v[0]) >= cut \
                    and float(v[1]) >= cut:
                g.write(line)
    return cut, kept
