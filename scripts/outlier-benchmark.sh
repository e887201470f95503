#!/usr/bin/env bash
# The outlier benchmark of docs/pose-graphs.md: intel and CSAIL with 1, 5, 10, 20 % random wrong
# loop closures (seeded, `slam optimize --inject-outliers F --seed S`, nothing committed), solved
# from the odometry start with each back end; RMS position error against the clean graph's
# least-squares optimum and GNC's outlier precision / recall and inlier recall.
# Usage: scripts/outlier-benchmark.sh [SLAM_BINARY] [SEED]   (datasets from SLAM_DATA_DIR)
# KERNELS="gm gnc-gm ..." picks the back ends; `+` joins per-class kernels of one run
# (odometry=huber:3+loop-closure=gm:1 is --kernel odometry=huber:3 --kernel loop-closure=gm:1).
set -euo pipefail
slam=${1:-${CARGO_TARGET_DIR:-target}/release/slam}
seed=${2:-1}
data=${SLAM_DATA_DIR:-$(dirname "$0")/../../shared/datasets}
dir=$data/posegraphs/se-sync
echo "| graph | wrong closures | back end | RMS error (m) | outlier precision / recall | inlier recall | inlier subgraph certified | time (s) |"
echo "|---|---|---|---|---|---|---|---|"
for file in intel CSAIL; do
  for f in 0.01 0.05 0.10 0.20; do
    for kernel in ${KERNELS:-none huber cauchy cauchy:0.3 gm gnc gnc-gm}; do
      kargs=()
      IFS=+ read -ra parts <<<"$kernel"
      for p in "${parts[@]}"; do kargs+=(--kernel "$p"); done
      json=$("$slam" optimize "$dir/$file.g2o" --init odometry "${kargs[@]}" \
        --inject-outliers "$f" --seed "$seed" --json)
      python3 - "$file" "$f" "$kernel" "$json" <<'PY'
import json, sys
name, f, kernel, js = sys.argv[1], float(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4])
o = js["outliers"]
d = o["decisions"]
pr = f'{d["outlier_precision"]:.3f} / {d["outlier_recall"]:.3f}' if d else "–"
ir = f'{d["inlier_recall"]:.3f}' if d else "–"
c = js["certificate"]
cert = ("yes" if c["certified"] else "NO") if c and "gnc" in kernel else "–"
print(f'| {name} | {o["added"]} ({f:.0%}) | {kernel} | {o["rms_position_error_m"]:.3f} | {pr} | {ir} | {cert} | {js["seconds"]["total"]:.2f} |')
PY
    done
  done
done
