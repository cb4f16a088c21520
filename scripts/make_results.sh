#!/usr/bin/env bash
# Regenerates the runs behind docs/RESULTS.md with 2 workers (~75 min on a 2-core machine), then
# their reports. OUT defaults to out/results; copy OUT/*/ into docs/results/ to publish.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-out/results}
PY=.venv/bin/python
# Main variants, 50 episodes each.
$PY scripts/evaluate.py --suite occlusion --episodes 50 --variants no_imagination,full --world-model layout,oracle --workers 2 --max-steps 300 --out "$OUT/occlusion50" --no-report
$PY scripts/evaluate.py --suite apartment --episodes 50 --variants no_imagination,frontier,random --workers 2 --out "$OUT/apartment50" --no-report
# The Table-2 ablations (layout), 20 episodes, with the full and no_imagination rows beside them.
$PY scripts/evaluate.py --suite occlusion --seeds 0-19 --variants no_imagination,full,n1,n5,beta02,beta08,no_E,no_S,no_R --world-model layout --workers 2 --max-steps 300 --out "$OUT/occlusion_ablations" --no-report
for d in occlusion50 apartment50 occlusion_ablations; do $PY scripts/report.py "$OUT/$d"; done
