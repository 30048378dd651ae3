#!/usr/bin/env bash
# Generator recipes at equal budget (issue 22 item 1): each row trains from scratch by
# `gentrack train generator` (batch 32, seed 0, the corpus's generator-training items: its
# validation items held out) and is evaluated after every stage on the generator-validation
# prompts (`eval generator --split validation`, w = 2.5, no execution, the plain ODE: the
# sampler's projection would hide what a recipe does to validity and jerk), never on the suite:
#   base   today's recipe (G_0's)
#   ema    the same with a moving average of the weights (decay 0.999) as the sampled generator
#   vel    joint-velocity and -acceleration terms on the implied clean motion (weights 1 and 1)
#   vspace the same terms on the velocity's error, alike at every flow time
#   drop2  condition dropout 0.2 (G_0's 0.1): more training of the unconditional branch guidance uses
#   lognorm flow times drawn logit-normal (0, 1) instead of uniform: more weight mid-path
#   tok    the caption's first 32 encoder tokens as tokens of the sequence beside the pooled
#          embedding (`--text-tokens 32`); from G_0 v2, its weights start the wider network
#   tok-vspace a new run from `tok`'s checkpoint (`--init`, fresh Adam moments) with vspace's
#          terms: G_0 v2's second stretch on the token network (run `tok` first)
#   tok-vspace3 the same with both terms weighted 3: smoothness bought harder, at what retrieval
#   noise  text-condition noise of half each embedding row's rms (`--text-noise 0.5`): robustness
#          to wording the generator never read
#   tokdrop a quarter of the token rows (all but the first) hidden (`--token-dropout 0.25`)
# Rows named g0v3-<row> start from the shipped G_0 v3 (`--init`, fresh Adam moments, its
# network and loss: text tokens and vspace's terms) with the row's flags over it; g0v3-base
# is its recipe continued, the control of g0v3-noise and g0v3-tokdrop (12-25).
# Rows named g0v2-<row> start from the shipped G_0 v2 instead (`--init`, fresh Adam moments) and
# keep its loss's choices (vspace's terms since 12-23) but for the row's own: g0v2-base is G_0 v2's
# recipe continued, the control of g0v2-drop2 and g0v2-lognorm (on 12-23 they started from the
# 9,300-step checkpoint, G_0's loss: g0v2-base was today's recipe, g0v2-vel and g0v2-vspace
# added the terms).
# SPLITS lists the prompt splits each stage is evaluated on (default "validation"; also
# validation-wording: the same motions in synonyms no caption uses; runs/generator-recipes/
# <row>@<steps>.<split>.json for a split but validation).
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
  [vel]="--joint-velocity-weight 1 --joint-acceleration-weight 1"
  [vspace]="--joint-velocity-weight 1 --joint-acceleration-weight 1 --smoothness-space velocity"
  [drop2]="--cond-dropout 0.2"
  [lognorm]="--time-sampling logit-normal:0,1"
  [tok]="--text-tokens 32"
  [noise]="--text-noise 0.5"
  [tokdrop]="--token-dropout 0.25"
)
for row in "${!flags[@]}"; do
  flags[g0v2-$row]="--init assets/generator/g0v2.safetensors ${flags[$row]}"
  flags[g0v3-$row]="--init assets/generator/g0v3.safetensors ${flags[$row]}"
done
flags[tok-vspace]="--init data/generator-recipes/tok.safetensors ${flags[tok]} ${flags[vspace]}"
flags[tok-vspace3]="--init data/generator-recipes/tok.safetensors ${flags[tok]} \
  --joint-velocity-weight 3 --joint-acceleration-weight 3 --smoothness-space velocity"
for row in ${ROWS:-base ema}; do
  out=data/generator-recipes/$row.safetensors
  for steps in ${STAGES:-1000 2000}; do
    # shellcheck disable=SC2086
    "${gentrack[@]}" train generator --steps "$steps" --batch 32 --seed 0 --save-every 100 \
      ${flags[$row]} --out "$out" --json > "runs/generator-recipes/$row.train@$steps.json"
    for split in ${SPLITS:-validation}; do
      if [ "$split" = validation ]; then tag=""; else tag=".$split"; fi
      "${gentrack[@]}" eval generator --ckpt "$out" --split "$split" --execute 0 \
        --joint-limits free --smooth-frames 0 --json \
        > "runs/generator-recipes/$row@$steps$tag.json"
    done
  done
done
