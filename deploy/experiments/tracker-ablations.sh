#!/usr/bin/env bash
# The tracker-v2 ablations at equal budget (BUDGET environment steps each, 1,228,800 by default:
# 200 iterations of 256 robots x 24 steps; seed 0; one physics thread each, so two run side by
# side on 2 cores):
#   ppo-old           PPO from fresh networks at T_0's std 0.3 with T_0's rates (rsl_rl's, not
#                     refitted) and PyTorch's output-layer init: the recipe before item 1's mends
#   ppo-mended        the same with the mends (rates fitted to the std, 0.01 output gain)
#   distill-default   DAgger from the released policy (T_0 v2's recipe, cut to the budget)
#   distill-residual  the same, actions residual to the reference's next joints
#   distill-base      the same as distill-default on the base pool alone (the wider pool's ablation)
# All on the wider pool `base-corpus` except distill-base, under today's MDP (the sampler, the
# critic's velocity, time-outs and reset velocity noise of item 1 cannot be switched off).
# Writes data/ablation/<row>.safetensors (the tracker table's ablation rows,
# deploy/tracker-table.sh), runs/ablation/<row>.validation.json (tracker-validation and base:
# the rows are compared on references no test split holds) and the curves
# assets/tracker/ablations.curves.png. Needs set-up, the corpus and the imported released policy
# (data/trackers/released.safetensors, made here when missing). GENTRACK=PATH runs a prebuilt
# gentrack instead of `cargo run`; ROWS picks rows.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -n "${GENTRACK:-}" ]; then gentrack=("$GENTRACK"); else gentrack=(cargo run --quiet --); fi
budget=${BUDGET:-1228800}
teacher=data/trackers/released.safetensors
mkdir -p data/ablation runs/ablation data/trackers
[ -f "$teacher" ] || "${gentrack[@]}" tracker import --out "$teacher"
common=(--budget "$budget" --robots 256 --seed 0 --threads 1 --save-every 20 --json)
declare -A command=(
  [ppo-old]="train tracker --pool base-corpus --init-std 0.3 --rates-at-spec-std --actor-output-gain 1"
  [ppo-mended]="train tracker --pool base-corpus --init-std 0.3"
  [distill-default]="train distill --teacher $teacher --pool base-corpus"
  [distill-residual]="train distill --teacher $teacher --pool base-corpus --action-mode reference-residual"
  [distill-base]="train distill --teacher $teacher --pool base"
)
rows=(${ROWS:-ppo-old ppo-mended distill-default distill-residual distill-base})
for row in "${rows[@]}"; do
  out=data/ablation/$row.safetensors
  # shellcheck disable=SC2086
  "${gentrack[@]}" ${command[$row]} "${common[@]}" --out "$out" > "runs/ablation/$row.json"
  "${gentrack[@]}" eval tracker --ckpt "$out" --split data/corpus/tracker-validation.toml \
    --split base --json > "runs/ablation/$row.validation.json"
done
runs=()
for row in ppo-old ppo-mended distill-default distill-residual; do
  f=data/ablation/$row.safetensors.metrics.jsonl
  [ -f "$f" ] && runs+=(--run "$row=$f")
done
"${gentrack[@]}" train compare --x steps --smooth 10 "${runs[@]}" \
  --out assets/tracker/ablations.curves.png --json > runs/ablation/compare.json
python3 - "${rows[@]}" <<'PY'
import json, sys
print("| row | validation SR (%) | validation MPJPE (mm) | validation MPJVE (m/s) | base SR (%) | base MPJPE (mm) |")
print("|---|---|---|---|---|---|")
for row in sys.argv[1:]:
    s = json.load(open(f"runs/ablation/{row}.validation.json"))["splits"]
    v, b = s["tracker-validation"], s["base"]
    print(f"| {row} | {v['sr_percent']:.1f} | {v['mpjpe_mm']:.1f} | {v['mpjve_mps']:.3f} | {b['sr_percent']:.1f} | {b['mpjpe_mm']:.1f} |")
PY
