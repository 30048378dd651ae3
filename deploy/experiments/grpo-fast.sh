#!/usr/bin/env bash
# FlowGRPO's update on every denoising step against Flow-GRPO-Fast's window of 2, on the same
# prompts, seeds and frozen judge (the released branch, generator alone updated:
# released-generator-only.toml and released-grpo-fast.toml), then one line per run and round: the update's seconds, the
# round's reward mean over its candidates, and the frozen validation prompts' S_exec (the same
# prompts and seed every round, so its change is the generator's). Writes
# runs/experiments/grpo-fast.csv. GENTRACK=PATH runs a prebuilt gentrack (its service binaries
# beside it).
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -n "${GENTRACK:-}" ]; then
  gentrack="$GENTRACK"
else
  cargo build --workspace --bins --quiet
  gentrack="${CARGO_TARGET_DIR:-target}/debug/gentrack"
fi
GENTRACK="$gentrack" bash deploy/released.sh
csv=runs/experiments/grpo-fast.csv
mkdir -p runs/experiments
echo "update,round,update_s,sde_steps_trained,reward_mean,reward_var,zero_variance_group_share,validation_s_exec_mean,validation_succ_percent,kl" > "$csv"
for row in released-generator-only released-grpo-fast; do
  dir="runs/experiments/$row"
  [ -f "$dir/summary.json" ] || "$gentrack" launch --config "deploy/experiments/$row.toml" --json > /dev/null
  python3 - "$row" "$dir/generator.metrics.jsonl" >> "$csv" <<'PY'
import json, sys
row, path = sys.argv[1], sys.argv[2]
for line in open(path):
    r = json.loads(line)
    g = r.get("grpo") or {}
    v = r.get("validation") or {}
    print(f"{row},{r['round']},{r['update_s']:.1f},{g.get('sde_steps', '')},{r['reward_mean']:.4f},{r['reward_var']:.4f},{r['zero_variance_group_share']:.3f},"
          f"{v.get('s_exec_mean', float('nan')):.4f},{v.get('succ_percent', float('nan')):.1f},{g.get('kl', float('nan')):.6f}")
PY
done
cat "$csv"
