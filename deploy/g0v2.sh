#!/usr/bin/env bash
# G_0 v2: the generator trained to competence (issue 22) by `gentrack train generator` on the
# corpus's generator-training items (the widened captions; the 384 validation motions held out),
# batch 32, seed 0, the recipe that won at equal budget on validation
# (deploy/experiments/generator-recipes.sh: today's, no weight average). Resumable: run it again
# with a larger STEPS to go on from the checkpoint (bit-exact). Its first 2,000 steps are the
# recipe run `base` (the same command and seed), so copying data/generator-recipes/base.* to OUT
# continues it. OUT and STEPS override the defaults; GENTRACK=PATH runs a prebuilt gentrack.
# The shipped assets/generator/g0v2.safetensors is this run stopped where the sitting ended
# (assets/generator/README.md has the stretches; the checkpoint records command and revision).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -n "${GENTRACK:-}" ]; then gentrack=("$GENTRACK"); else gentrack=(cargo run --quiet --); fi
out=${OUT:-data/train/g0v2.safetensors}
"${gentrack[@]}" train generator --steps "${STEPS:-20000}" --batch 32 --seed 0 --save-every 100 \
  --out "$out" --json
