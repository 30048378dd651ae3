#!/usr/bin/env bash
# Builds gentrack with candle's CUDA backend and checks it with a short training stretch of each
# network (tracker, generator, TMR-G1), so that a machine with a GPU is used at once. Needs a Rust toolchain and nvcc (candle's
# kernels are compiled at build time) and the registry data (deploy/setup.sh, the library, the
# corpus). Each check's JSON names the device it trained on; the script fails unless it is `cuda`.
#   bash deploy/cuda-check.sh            # writes runs/cuda-check/
set -euo pipefail
cd "$(dirname "$0")/.."
command -v nvcc > /dev/null || { echo "cuda-check: no nvcc on this machine: candle's CUDA kernels cannot be built" >&2; exit 2; }
cargo build --release --features cuda --bin gentrack
gentrack="${CARGO_TARGET_DIR:-target}/release/gentrack"
out=runs/cuda-check
rm -rf "$out" && mkdir -p "$out"
device() { python3 -c "import json,sys; r=json.load(open(sys.argv[1])); print(r['device'])" "$1"; }
# PPO on candle's autograd (the CPU path is for CPUs): 4 iterations of 1,024 robots.
start=$(date +%s)
"$gentrack" train tracker --pool base --robots 1024 --seed 0 --init-std 0.3 --budget 98304 \
  --out "$out/tracker.safetensors" --json > "$out/tracker.json"
echo "cuda-check: tracker: $(($(date +%s) - start)) s on $(device "$out/tracker.json")"
start=$(date +%s)
"$gentrack" train generator --steps 50 --batch 64 --out "$out/generator.safetensors" --json > "$out/generator.json"
echo "cuda-check: generator: $(($(date +%s) - start)) s on $(device "$out/generator.json")"
start=$(date +%s)
"$gentrack" train tmr --steps 50 --out "$out/tmr.safetensors" --json > "$out/tmr.json"
echo "cuda-check: TMR-G1: $(($(date +%s) - start)) s on $(device "$out/tmr.json")"
for f in tracker generator tmr; do
  [ "$(device "$out/$f.json")" = cuda ] || { echo "cuda-check: $f trained on $(device "$out/$f.json"), not cuda" >&2; exit 1; }
done
echo "cuda-check: every network trained on CUDA; checkpoints in $out"
