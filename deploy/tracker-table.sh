#!/usr/bin/env bash
# The README's tracker table: every controller on every split (base, registry-heldout, dance,
# wild) in each engine, one `gentrack eval tracker` each, with `--json` kept in
# runs/tracker-table/<engine>/<row>.json and the table printed as Markdown. Needs set-up, the
# library, the corpus (the Wild split) and, for MuJoCo, a build with `--features mujoco`
# (GENTRACK=PATH: that binary; ENGINES="rapier mujoco" by default). Rows whose checkpoint is
# missing are skipped with a note (the released ones come from deploy/released.sh and the
# post-training run the README describes, the ablations from deploy/experiments/tracker-ablations.sh,
# T_0 v2's PPO stage from the command in assets/tracker/README.md).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -n "${GENTRACK:-}" ]; then gentrack=("$GENTRACK"); else gentrack=(cargo run --quiet --features mujoco --); fi
out=runs/tracker-table
splits=(--split base --split registry-heldout --split dance --split wild)
rows=(
  "T_0 v2 (distilled from the released policy, wider pool)|--ckpt assets/tracker/t0v2.safetensors"
  "T_0 v2 then PPO (300 actor iterations, not kept)|--ckpt data/trackers/t0v2-ppo.safetensors"
  "ablation, 1.23 M steps: DAgger (T_0 v2's recipe)|--ckpt data/ablation/distill-default.safetensors"
  "ablation, 1.23 M steps: DAgger, residual actions|--ckpt data/ablation/distill-residual.safetensors"
  "ablation, 1.23 M steps: DAgger, base pool only|--ckpt data/ablation/distill-base.safetensors"
  "ablation, 1.23 M steps: PPO, mended recipe|--ckpt data/ablation/ppo-mended.safetensors"
  "ablation, 1.23 M steps: PPO, T_0's rates and init|--ckpt data/ablation/ppo-old.safetensors"
  "T_0|--ckpt assets/tracker/t0.safetensors"
  "untrained (seed 0)|--controller untrained"
  "PD holding the reference joints|--controller pd"
  "holosoma PPO policy (external, ONNX through tract)|--controller external"
  "holosoma FastSAC policy (external, ONNX through tract)|--controller external-fastsac"
  "released T_0 (imported, critic warmed up)|--ckpt data/trackers/released-t0.safetensors"
  "released, post-trained here|--ckpt data/trackers/released-post.safetensors"
)
mkdir -p "$out"
list="$out/rows.txt"
: > "$list"
for engine in ${ENGINES:-rapier mujoco}; do
  mkdir -p "$out/$engine"
  for row in "${rows[@]}"; do
    name="${row%%|*}" args="${row#*|}"
    file="$out/$engine/$(echo "$name" | tr -c 'a-zA-Z0-9_\n' '-' | tr -s '-').json"
    ckpt=$(echo "$args" | sed -n 's/.*--ckpt \([^ ]*\).*/\1/p')
    if [ -n "$ckpt" ] && [ ! -f "$ckpt" ]; then echo "tracker-table: $ckpt missing, row '$name' skipped" >&2; continue; fi
    if [ ! -f "$file" ]; then
      echo "tracker-table: $engine: $name" >&2
      # shellcheck disable=SC2086
      "${gentrack[@]}" eval tracker $args "${splits[@]}" --engine "$engine" --json > "$file.tmp"
      mv "$file.tmp" "$file"
    fi
    echo "$engine|$name|$file" >> "$list"
  done
done
python3 - "$list" <<'PY'
import json, sys
rows = [l.rstrip("\n").split("|") for l in open(sys.argv[1])]
splits = ["base", "registry-heldout", "dance", "wild"]
head = ["controller", "engine"] + [f"SR {s} (%)" for s in splits] + [f"MPJPE {s} (mm)" for s in splits]
head += ["all: MPJPE (mm)", "E_g (mm)", "MPJVE (m/s)", "RootVelErr (m/s)"]
print("| " + " | ".join(head) + " |")
print("|" + "---|" * len(head))
for name in dict.fromkeys(n for _, n, _ in rows):
    for engine, n, path in rows:
        if n != name:
            continue
        r = json.load(open(path))
        sp, a = r["splits"], r["all"]
        cells = [name, engine] + [f"{sp[s]['sr_percent']:.1f}" for s in splits]
        cells += [f"{sp[s]['mpjpe_mm']:.1f}" for s in splits]
        cells += [f"{a['mpjpe_mm']:.1f}", f"{a['e_g_mm']:,.1f}", f"{a['mpjve_mps']:.3f}", f"{a['root_vel_err_mps']:.3f}"]
        print("| " + " | ".join(cells) + " |")
PY
