#!/usr/bin/env bash
# Regenerates the table of docs/pose-graphs.md: every SE-Sync benchmark file optimised with
# chordal initialisation + sparse_pose_adjustment on SE-Sync's objective + certificate.
# Usage: scripts/pose-graph-table.sh [SLAM_BINARY]   (datasets from SLAM_DATA_DIR or ../shared/datasets)
set -euo pipefail
slam=${1:-${CARGO_TARGET_DIR:-target}/release/slam}
data=${SLAM_DATA_DIR:-$(dirname "$0")/../../shared/datasets}
dir=$data/posegraphs/se-sync
# name | file | published F* (SE-Sync Table 1, or 2 × Cartan-Sync Table I) | Cartan-Sync time (s)
rows="CSAIL|CSAIL.g2o|31.70|0.23
intel|intel.g2o|52.35|0.71
manhattan|manhattan.g2o|6432|0.60
city10000|city10000.g2o|638.6|4.95
ais2klinik|ais2klinik.g2o|188.5|53.65
KITTI_00|kitti_00.g2o|125.70|1.34
KITTI_02|kitti_02.g2o|108.36|1.29
KITTI_05|kitti_05.g2o|276.6|0.44
KITTI_06|kitti_06.g2o|35.32|0.14
KITTI_07|kitti_07.g2o|23.94|0.26
KITTI_09|kitti_09.g2o|61.30|0.43"
echo "| dataset | published F* | our F* | rel. diff | certified (gap, λmin) | iterations | our time (s): init + solve + certificate | Cartan-Sync time (s) |"
echo "|---|---|---|---|---|---|---|---|"
while IFS='|' read -r name file fstar ptime; do
  json=$("$slam" optimize "$dir/$file" --optimizer sparse_pose_adjustment --json)
  python3 - "$name" "$fstar" "$ptime" "$json" <<'PY'
import json, sys
name, fstar, ptime, js = sys.argv[1], float(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4])
c, s = js["certificate"], js["seconds"]
cert = f'{"yes" if c["certified"] else "NO"} ({c["gap"]:.1e}, {c["lambda_min"]:.1e})'
t = f'{s["total"]:.2f} = {s["init"]:.2f} + {s["solve"]:.2f} + {s["certify"]:.2f}'
print(f'| {name} | {sys.argv[2]} | {js["F"]:.6g} | {(js["F"]-fstar)/fstar:+.1e} | {cert} | {js["iterations"]} | {t} | {ptime} |')
PY
done <<< "$rows"
