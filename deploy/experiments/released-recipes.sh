#!/usr/bin/env bash
# Post-training recipes of the released policy at equal wall time: from the released branch's
# T_0 (deploy/released.sh), PPO on the base pool with each learning rate in LRS, in STRETCHES
# stretches of STEPS environment steps each (resumed runs), every stretch validated on the base
# pool itself (training data: no test split chooses a recipe). Writes
# runs/released-recipes/lr<LR>/{ckpt.safetensors,val-<k>.json} and one line per stretch to
# runs/released-recipes/curves.csv (lr, stretch, env steps, wall seconds, base SR, base MPJPE).
# GENTRACK=PATH runs a prebuilt gentrack.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -n "${GENTRACK:-}" ]; then gentrack=("$GENTRACK"); else gentrack=(cargo run --quiet --); fi
bash deploy/released.sh
root=runs/released-recipes
mkdir -p "$root"
csv="$root/curves.csv"
[ -f "$csv" ] || echo "learning_rate,stretch,env_steps,wall_s,base_sr_percent,base_mpjpe_mm" > "$csv"
for lr in ${LRS:-1e-3 1e-4}; do
  dir="$root/lr$lr"
  mkdir -p "$dir"
  for k in $(seq 1 "${STRETCHES:-3}"); do
    [ -f "$dir/val-$k.json" ] && continue
    budget=$((k * ${STEPS:-153600}))
    start=$(date +%s.%N)
    "${gentrack[@]}" train tracker --pool base --init data/trackers/released-t0.safetensors \
      --learning-rate "$lr" --budget "$budget" --robots 64 --seed 0 \
      --out "$dir/ckpt.safetensors" --json > "$dir/train-$k.json"
    wall=$(echo "$(date +%s.%N) - $start" | bc)
    "${gentrack[@]}" eval tracker --ckpt "$dir/ckpt.safetensors" --split base --json > "$dir/val-$k.json"
    python3 -c "import json,sys; r=json.load(open('$dir/val-$k.json')); print('$lr,$k,$budget,$wall,%.1f,%.1f' % (r['all']['sr_percent'], r['all']['mpjpe_mm']))" >> "$csv"
  done
done
cat "$csv"
