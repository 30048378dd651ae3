#!/usr/bin/env bash
# PPO recipes for a fresh tracker at equal CPU time: SPEC.md section 4's (5 epochs x 4
# minibatches, 512-256-128) against two cheaper ones, on the base pool (T_0's command: 256 robots,
# seed 0, initial std 0.3). Each recipe trains in resumed stretches of STRETCH environment steps
# until its iterations' CPU seconds (every thread of the process, the metrics' `cpu_s`) reach
# CPU_S, then is validated on the base pool itself (training data: no test split chooses a
# recipe). Writes runs/tracker-recipes/<name>/{ckpt.safetensors,val.json}, and
# assets/tracker/recipes.curves.png with the curves against CPU seconds
# (`gentrack train compare`). GENTRACK=PATH runs a prebuilt gentrack.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -n "${GENTRACK:-}" ]; then gentrack=("$GENTRACK"); else gentrack=(cargo run --quiet --); fi
root=runs/tracker-recipes
mkdir -p "$root"
declare -A flags=(
  [spec]=""
  [epochs3-mb2]="--epochs 3 --minibatches 2"
  [hidden256]="--hidden 256,128,64"
)
stretch=${STRETCH:-184320}
for name in spec epochs3-mb2 hidden256; do
  dir="$root/$name"
  mkdir -p "$dir"
  budget=0
  while :; do
    spent=0
    if [ -f "$dir/ckpt.safetensors.metrics.jsonl" ]; then
      spent=$(python3 -c "import json; print(sum(json.loads(l).get('cpu_s') or 0 for l in open('$dir/ckpt.safetensors.metrics.jsonl')))")
      budget=$(python3 -c "import json; print(json.loads(open('$dir/ckpt.safetensors.metrics.jsonl').readlines()[-1])['total_env_steps'])")
    fi
    python3 -c "import sys; sys.exit(0 if $spent < ${CPU_S:-900} else 1)" || break
    budget=$((budget + stretch))
    # shellcheck disable=SC2086
    "${gentrack[@]}" train tracker --pool base --robots 256 --seed 0 --init-std 0.3 \
      ${flags[$name]} --budget "$budget" --out "$dir/ckpt.safetensors" --json > "$dir/train.json"
  done
  [ -f "$dir/val.json" ] || "${gentrack[@]}" eval tracker --ckpt "$dir/ckpt.safetensors" --split base --json > "$dir/val.json"
done
"${gentrack[@]}" train compare --x cpu --smooth 30 \
  --run spec="$root/spec/ckpt.safetensors.metrics.jsonl" \
  --run epochs3-mb2="$root/epochs3-mb2/ckpt.safetensors.metrics.jsonl" \
  --run hidden256="$root/hidden256/ckpt.safetensors.metrics.jsonl" \
  --out assets/tracker/recipes.curves.png --json > "$root/compare.json"
cat "$root/compare.json"
