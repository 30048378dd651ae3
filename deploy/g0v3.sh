#!/usr/bin/env bash
# G_0 v3: G_0 v2's two stretches (deploy/g0v2.sh: G_0's loss from scratch, then a new run from
# its weights with the joint-smoothness terms on the velocity's error) on the network that reads
# the caption's first 32 encoder tokens beside the pooled embedding (`--text-tokens 32`, the
# recipe row `tok`, then `tok-vspace`, of deploy/experiments/generator-recipes.sh, which won
# there on validation), then a third stretch: a new run from stretch 2's weights with the same
# terms and seed 1 (fresh Adam moments). PLAIN_STEPS, STEPS and CONT_STEPS set the stretches'
# lengths (default 4,000, 13,000 and 6,200: the shipped assets/generator/g0v3.safetensors is
# stretch 3's checkpoint, recorded in its metadata and in assets/generator/README.md).
# Resumable, as deploy/g0v2.sh is. GENTRACK=PATH runs a prebuilt gentrack.
set -euo pipefail
cd "$(dirname "$0")"
plain=${PLAIN:-data/train/g0v3-plain.safetensors}
out=${OUT:-data/train/g0v3.safetensors}
cont=${CONT:-data/train/g0v3-cont.safetensors}
PLAIN=$plain OUT=$out PLAIN_STEPS=${PLAIN_STEPS:-4000} STEPS=${STEPS:-13000} \
  FLAGS="--text-tokens 32" bash g0v2.sh
cd ..
if [ -n "${GENTRACK:-}" ]; then gentrack=("$GENTRACK"); else gentrack=(cargo run --quiet --); fi
"${gentrack[@]}" train generator --steps "${CONT_STEPS:-6200}" --batch 32 --seed 1 --save-every 100 \
  --init "$out" --text-tokens 32 --joint-velocity-weight 1 --joint-acceleration-weight 1 \
  --smoothness-space velocity --out "$cont" --json
