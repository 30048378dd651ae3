#!/usr/bin/env bash
# Every row of the paper's tables, from the same T_0 and G_0 with matched budgets, then one report
# over all of them (runs/experiments-report/report.md). The GenTrack row runs first: final-g-replay
# and strong-judge start from its final generator and tracker. A row whose final evaluation
# exists is not run again (RERUN=1 runs every row afresh; delete runs/experiments/<row> to redo one).
# About 5 minutes a row on 2 cores (the loop, then its final evaluation).
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --workspace --bins --quiet
gentrack="${CARGO_TARGET_DIR:-target}/debug/gentrack"
rows=(gentrack no-update tracker-only generator-only reference-only final-g-replay
  no-exec-reward success-reward current-judge rw-sft dpo filtered-sft strong-judge
  no-kl no-rehearsal no-anchors)
for row in "${rows[@]}"; do
  if [ -z "${RERUN:-}" ] && [ -f "runs/experiments/$row/final/evaluation.json" ]; then
    echo "run-all: $row done before" >&2
    continue
  fi
  echo "run-all: $row" >&2
  # A finished run folder would only resume past its last round: start the row afresh.
  rm -rf "runs/experiments/$row"
  "$gentrack" experiment "deploy/experiments/$row.toml" >/dev/null
done
dirs=()
for row in "${rows[@]}"; do dirs+=("runs/experiments/$row"); done
"$gentrack" report --evaluate --out runs/experiments-report "${dirs[@]}"
