#!/bin/bash
# Paired, alternated runs of two `slam` builds on one log (docs/performance.md).
# usage: scripts/paired-runs.sh TAG N PIPELINE LOG RELATIONS|- BIN_BEFORE BIN_AFTER [slam run args]
# Prints per run: binary, run, wall s, user s, system s, peak RSS KiB, relations error (m),
# trajectory sha256 (12 digits). Outputs go to ${OUT:-/tmp/paired}/TAG-<binary>-<run>.
set -euo pipefail
TAG=$1; N=$2; PIPE=$3; LOG=$4; REL=$5; A=$6; B=$7; shift 7
OUT=${OUT:-/tmp/paired}; mkdir -p "$OUT"
rel=(); [ "$REL" != "-" ] && rel=(--relations "$REL")
printf 'binary\trun\twall_s\tuser_s\tsys_s\tpeak_kib\terror_m\ttrajectory\n'
for i in $(seq 1 "$N"); do
  for bin in "$A" "$B"; do
    name=$(basename "$(dirname "$(dirname "$(dirname "$bin")")")")-$(basename "$bin")
    dir="$OUT/$TAG-$name-$i"
    /usr/bin/time -f "%e\t%U\t%S\t%M" -o "$OUT/time" "$bin" run "$PIPE" --input "$LOG" \
        "${rel[@]}" --seed 1 --out "$dir" "$@" > "$OUT/log" 2>&1
    err=$(python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print('%.4f' % d['evaluation']['relations_freiburg']['translation_abs']['mean'])" "$dir/run.json" 2>/dev/null || echo -)
    printf '%s\t%s\t%s\t%s\t%s\n' "$name" "$i" "$(cat "$OUT/time")" "$err" \
        "$(sha256sum "$dir/trajectory.tum" | cut -c1-12)"
  done
done
