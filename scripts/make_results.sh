#!/usr/bin/env bash
# Regenerates the runs behind docs/RESULTS.md (2 workers; ~50 min on a 2-core machine), then the
# reports. OUT defaults to out/results; copy OUT/*/results.jsonl to docs/results/ to publish.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-out/results}
PY=.venv/bin/python
SEEDS=${SEEDS:-0-19}
$PY scripts/evaluate.py --suite occlusion --seeds "$SEEDS" --variants no_imagination --workers 2 --max-steps 300 --out "$OUT/occlusion" --no-report
$PY scripts/evaluate.py --suite occlusion --seeds "$SEEDS" --variants full --world-model layout,oracle --workers 2 --max-steps 300 --resume --out "$OUT/occlusion" --no-report
$PY scripts/evaluate.py --suite occlusion --seeds "$SEEDS" --variants n1,n5,beta02,beta08,no_E,no_S,no_R --world-model layout --workers 2 --max-steps 300 --resume --out "$OUT/occlusion" --no-report
$PY scripts/evaluate.py --suite apartment --seeds "$SEEDS" --variants no_imagination,frontier,random --workers 2 --out "$OUT/apartment" --no-report
$PY scripts/report.py "$OUT/occlusion"
$PY scripts/report.py "$OUT/apartment"
