#!/usr/bin/env bash
# Regenerates the runs behind docs/RESULTS.md with 2 workers (~3 h on a 2-core machine), then
# their reports. OUT defaults to out/results; copy OUT/*/ into docs/results/ to publish.
# Every folder's runs.jsonl records the commit each invocation ran.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-out/results}
PY=.venv/bin/python
EV="$PY scripts/evaluate.py --workers 2 --no-report"
# Occlusion, 50 episodes: the main variants (layout and oracle), the frontier baseline and the
# Table-2 ablations with layout; the ablations with the oracle on seeds 0-19.
$EV --suite occlusion --episodes 50 --variants no_imagination,frontier,full --world-model layout,oracle --max-steps 300 --out "$OUT/occlusion50"
$EV --suite occlusion --episodes 50 --variants n1,n5,beta02,beta08,no_E,no_S,no_R --world-model layout --max-steps 300 --out "$OUT/occlusion50" --resume
$EV --suite occlusion --seeds 0-19 --variants n1,n5,beta02,beta08,no_E,no_S,no_R --world-model oracle --max-steps 300 --out "$OUT/occlusion50" --resume
# Hidden hazards, 50 episodes (the risk term's suite).
$EV --suite unknown_risk --episodes 50 --variants no_imagination,frontier,full --world-model layout,oracle --max-steps 300 --out "$OUT/unknown_risk50"
$EV --suite unknown_risk --episodes 50 --variants no_R --world-model layout --max-steps 300 --out "$OUT/unknown_risk50" --resume
# Apartments (ObjectNav-like), 50 episodes: the observation navigator and the baselines.
$EV --suite apartment --episodes 50 --variants no_imagination,frontier,random --out "$OUT/apartment50"
# World-model fidelity (noisy_oracle miss x hallucination grid, seeds 0-19) and imagination latency (seeds 0-9).
$EV --suite occlusion --seeds 0-19 --variants full --sweep --max-steps 300 --out "$OUT/fidelity_sweep20"
$EV --suite occlusion --seeds 0-9 --variants full --world-model layout --latency fixed:1,fixed:3,fixed:9 --max-steps 300 --out "$OUT/latency10"
for d in occlusion50 unknown_risk50 apartment50 fidelity_sweep20 latency10; do $PY scripts/report.py "$OUT/$d"; done
