#!/usr/bin/env bash
# Every row of the paper's tables, from the same T_0 and G_0 with matched budgets, then one report
# over all of them (runs/experiments-report/report.md). Every row runs in both branches: the
# own-T_0 branch (T_0 v2) and, as released-<row>, the released branch (T_0: holosoma's released
# policy, made by deploy/released.sh); the report gives each branch its own tables. Each
# branch's GenTrack row runs first: its final-g-replay starts from its final generator. SEEDS="0 1 2" runs every row with
# each seed (seed 0: the config's own folder; seed N: runs/experiments/<row>-sN), and the report
# shows their spread. A row whose loop finished (`final/final.json`) is not run again (RERUN=1
# runs every row afresh; delete its folder to redo one). The loops run without their own
# reports (`--no-report`): the one report at the end measures every row at its scale. About
# 40 s a row and seed on 2 cores (12-24), and about 2 minutes a row for the report at 256 prompts.
# ROWS="gentrack no-update ..." runs only those rows (in that order), REPORT=DIR writes the
# report elsewhere, PROMPTS and EXECUTE set how much of the held-out suite each generator row is
# measured on and executed (default all 1,024 prompts, all executed by the fixed executor),
# ROUND_PROMPTS how many each round's generator is measured on for the curves (default 256; 0
# none), and
# GENTRACK=PATH uses a gentrack binary (with its service binaries beside
# it) instead of building one, so a long run is not disturbed by rebuilds of the checkout.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -n "${GENTRACK:-}" ]; then
  gentrack="$GENTRACK"
else
  cargo build --workspace --bins --quiet
  gentrack="${CARGO_TARGET_DIR:-target}/debug/gentrack"
fi
all_rows="gentrack no-update tracker-only generator-only reference-only frozen-g0-replay final-g-replay
  no-exec-reward success-reward current-judge rw-sft dpo filtered-sft strong-judge
  no-kl no-rehearsal no-anchors
  released-gentrack released-no-update released-tracker-only released-generator-only
  released-reference-only released-frozen-g0-replay released-final-g-replay
  released-no-exec-reward released-success-reward released-current-judge released-rw-sft
  released-dpo released-filtered-sft released-strong-judge
  released-no-kl released-no-rehearsal released-no-anchors"
read -r -a rows <<<"$(echo ${ROWS:-$all_rows})"
for row in "${rows[@]}"; do
  [ -f "deploy/experiments/$row.toml" ] || { echo "run-all: ROWS names $row, but deploy/experiments/$row.toml does not exist" >&2; exit 2; }
  # The released branch starts from holosoma's released policy, made here once; the strong-judge
  # row is judged by that policy imported, the generator tables' fixed executor.
  case "$row" in
    released-*) GENTRACK="$gentrack" bash deploy/released.sh ;;
    strong-judge)
      [ -f data/trackers/released.safetensors ] ||
        "$gentrack" tracker import --out data/trackers/released.safetensors >/dev/null
      ;;
  esac
done
dirs=()
for seed in ${SEEDS:-0}; do
  for row in "${rows[@]}"; do
    dir="runs/experiments/$row" seed_args=()
    if [ "$seed" != 0 ]; then dir="$dir-s$seed" seed_args=(--seed "$seed"); fi
    dirs+=("$dir")
    # final/final.json: gentrack_node::run_dir::FINAL_DIR / gentrack_records::FINAL_RECORD.
    if [ -z "${RERUN:-}" ] && [ -f "$dir/final/final.json" ]; then
      echo "run-all: $dir done before" >&2
      continue
    fi
    echo "run-all: $dir" >&2
    # A finished run folder would only resume past its last round: start the row afresh.
    rm -rf "$dir"
    "$gentrack" experiment --no-report "deploy/experiments/$row.toml" "${seed_args[@]+"${seed_args[@]}"}" >/dev/null
  done
done
"$gentrack" report --evaluate --prompts "${PROMPTS:-1024}" --execute "${EXECUTE:-1024}" \
  --round-prompts "${ROUND_PROMPTS:-256}" --out "${REPORT:-runs/experiments-report}" "${dirs[@]}"
