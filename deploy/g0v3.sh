#!/usr/bin/env bash
# G_0 v3: G_0 v2's two stretches (deploy/g0v2.sh: G_0's loss from scratch, then a new run from
# its weights with the joint-smoothness terms on the velocity's error) on the network that reads
# the caption's first 32 encoder tokens beside the pooled embedding (`--text-tokens 32`, the
# recipe row `tok`, then `tok-vspace`, of deploy/experiments/generator-recipes.sh, which won
# there on validation). PLAIN_STEPS and STEPS set the stretches' lengths (default 4,000 and
# 13,000: the shipped assets/generator/g0v3.safetensors's, recorded in its metadata and in
# assets/generator/README.md).
# Resumable, as deploy/g0v2.sh is. GENTRACK=PATH runs a prebuilt gentrack.
set -euo pipefail
cd "$(dirname "$0")"
PLAIN=${PLAIN:-data/train/g0v3-plain.safetensors} OUT=${OUT:-data/train/g0v3.safetensors} \
  PLAIN_STEPS=${PLAIN_STEPS:-4000} STEPS=${STEPS:-13000} FLAGS="--text-tokens 32" exec bash g0v2.sh
