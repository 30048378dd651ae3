#!/usr/bin/env bash
# The released branch's T_0 (the paper's SONIC-Released analogue): holosoma-inference's released
# PPO policy imported as a project tracker (its normaliser and layers, a fresh critic, action std
# 0.1, provenance of the pinned wheel), then its critic warmed up on the base pool with the actor
# held bit-identical until the value loss settles. Writes data/trackers/released.safetensors and
# data/trackers/released-t0.safetensors (git-ignored: the weights are holosoma's, made here from
# the wheel set-up fetched). Deterministic for the seed; does nothing when the T_0 exists.
# GENTRACK=PATH runs a prebuilt gentrack instead of `cargo run`.
set -euo pipefail
cd "$(dirname "$0")/.."
out=data/trackers
if [ -f "$out/released-t0.safetensors" ]; then
  echo "released.sh: $out/released-t0.safetensors exists" >&2
  exit 0
fi
if [ -n "${GENTRACK:-}" ]; then gentrack=("$GENTRACK"); else gentrack=(cargo run --quiet --); fi
mkdir -p "$out"
# The import is also the generator tables' fixed executor, named by its digest in every table and
# the key of every cached evaluation: made once, never made again over an existing file.
[ -f "$out/released.safetensors" ] || "${gentrack[@]}" tracker import --out "$out/released.safetensors"
"${gentrack[@]}" train tracker --pool base --init "$out/released.safetensors" \
  --critic-warmup --stop-after-warmup --budget 1000000 --robots 64 --seed 0 \
  --out "$out/released-t0.safetensors"
