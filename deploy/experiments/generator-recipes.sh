#!/usr/bin/env bash
# Generator recipes at equal budget (issue 22 item 1): each row trains from scratch by
# `gentrack train generator` (batch 32, seed 0, the corpus's generator-training items: its
# validation items held out) and is evaluated after every stage on the generator-validation
# prompts (`eval generator --split validation`, w = 2.5, no execution), never on the suite:
#   base   today's recipe (G_0's)
#   ema    the same with a moving average of the weights (decay 0.999) as the sampled generator
# STAGES lists the cumulative steps of the stages (default "1000 2000"); ROWS picks rows, so two
# run side by side on 2 cores (RAYON_NUM_THREADS=1 each). A stage already trained resumes
# (bit-exact). Writes data/generator-recipes/<row>.safetensors (+ optimiser file, metrics, curves)
# and runs/generator-recipes/<row>@<steps>.json. GENTRACK=PATH runs a prebuilt gentrack.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -n "${GENTRACK:-}" ]; then gentrack=("$GENTRACK"); else gentrack=(cargo run --quiet --); fi
mkdir -p data/generator-recipes runs/generator-recipes
declare -A flags=(
  [base]=""
  [ema]="--ema-decay 0.999"
)
for row in ${ROWS:-base ema}; do
  out=data/generator-recipes/$row.safetensors
  for steps in ${STAGES:-1000 2000}; do
    # shellcheck disable=SC2086
    "${gentrack[@]}" train generator --steps "$steps" --batch 32 --seed 0 --save-every 100 \
      ${flags[$row]} --out "$out" --json > "runs/generator-recipes/$row.train@$steps.json"
    "${gentrack[@]}" eval generator --ckpt "$out" --split validation --execute 0 --json \
      > "runs/generator-recipes/$row@$steps.json"
  done
done
