#!/usr/bin/env bash
# shellcheck disable=SC2086 # FLAGS holds several flags
# G_0 v2: the generator trained to competence (issue 22) by `gentrack train generator` on the
# corpus's generator-training items (the widened captions; the 384 validation motions held out),
# batch 32, seed 0, in two stretches, each the recipe that won at equal budget on validation
# (deploy/experiments/generator-recipes.sh):
#   1. today's recipe from scratch (no weight average), PLAIN_STEPS steps (default 9,300, where
#      the 12-22 sitting stopped) -> data/train/g0v2-plain.safetensors;
#   2. a new run from stretch 1's weights (`--init`, fresh Adam moments) with the joint-velocity
#      and -acceleration terms on the velocity's error (weights 1 and 1, the recipe row `vspace`),
#      STEPS steps -> OUT (default data/train/g0v2.safetensors).
# Resumable: run it again with larger step counts to go on from the checkpoints (bit-exact). The
# shipped assets/generator/g0v2.safetensors is stretch 2 at 16,400 steps, the 12-23 checkpoint
# best on validation (assets/generator/README.md has the stretches; each checkpoint records its
# command and revision). GENTRACK=PATH runs a prebuilt gentrack; FLAGS adds choices of the
# network to both stretches (deploy/g0v3.sh: `--text-tokens 32`).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -n "${GENTRACK:-}" ]; then gentrack=("$GENTRACK"); else gentrack=(cargo run --quiet --); fi
plain=${PLAIN:-data/train/g0v2-plain.safetensors}
out=${OUT:-data/train/g0v2.safetensors}
"${gentrack[@]}" train generator --steps "${PLAIN_STEPS:-9300}" --batch 32 --seed 0 --save-every 100 \
  ${FLAGS:-} --out "$plain" --json
"${gentrack[@]}" train generator --steps "${STEPS:-20000}" --batch 32 --seed 0 --save-every 100 \
  --init "$plain" ${FLAGS:-} --joint-velocity-weight 1 --joint-acceleration-weight 1 \
  --smoothness-space velocity --out "$out" --json
