#!/usr/bin/env bash
# T_0 v2: the project's own tracker (the lookahead layout, SPEC.md's networks) distilled by DAgger
# from holosoma-inference's released PPO policy (imported as data/trackers/released.safetensors
# when missing), on the wider training pool (base clips and 256 corpus training motions; needs
# `gentrack corpus build`), 256 robots, seed 0. Resumable: run it again with a larger BUDGET to go
# on from the checkpoint. OUT, POOL and BUDGET override the defaults; GENTRACK=PATH runs a
# prebuilt gentrack instead of `cargo run`. The shipped assets/tracker/t0v2.safetensors is this
# run stopped at 2,334,720 steps (BUDGET=2334720 reproduces it; assets/tracker/README.md has the
# stretch, and its provenance the command, revision, budget and wall time).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -n "${GENTRACK:-}" ]; then gentrack=("$GENTRACK"); else gentrack=(cargo run --quiet --); fi
teacher=data/trackers/released.safetensors
out=${OUT:-data/trackers/t0v2.safetensors}
mkdir -p data/trackers "$(dirname "$out")"
if [ ! -f "$teacher" ]; then
  "${gentrack[@]}" tracker import --out "$teacher"
fi
"${gentrack[@]}" train distill --teacher "$teacher" --pool "${POOL:-base-corpus}" \
  --budget "${BUDGET:-6000000}" --robots 256 --seed 0 --save-every 20 --out "$out"
