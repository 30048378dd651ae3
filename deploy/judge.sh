#!/usr/bin/env bash
# Which tracker the loop starts from and judges with (deploy/loop.toml's tracker.init): the better
# of T_0 v2 and the released T_0 on references no test split holds, the corpus's
# `tracker-validation` motions (64 procedural training motions after the tracker pool's, written
# by `gentrack corpus build`), by success rate, then MPJPE. Prints the table and the choice; the
# evaluations stay in runs/judge/. Needs set-up, the corpus, and the released T_0 (made here by
# deploy/released.sh when missing). GENTRACK=PATH runs a prebuilt gentrack instead of `cargo run`.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -n "${GENTRACK:-}" ]; then gentrack=("$GENTRACK"); else gentrack=(cargo run --quiet --); fi
validation=data/corpus/tracker-validation.toml
if [ ! -f "$validation" ]; then
  echo "judge.sh: $validation missing (run \`gentrack corpus build\`)" >&2
  exit 1
fi
if [ ! -f data/trackers/released-t0.safetensors ]; then
  GENTRACK="${GENTRACK:-}" bash deploy/released.sh
fi
out=runs/judge
mkdir -p "$out"
candidates=(
  "T_0 v2|assets/tracker/t0v2.safetensors"
  "released T_0|data/trackers/released-t0.safetensors"
)
list="$out/candidates.txt"
: > "$list"
for c in "${candidates[@]}"; do
  name="${c%%|*}" ckpt="${c#*|}"
  file="$out/$(basename "$ckpt" .safetensors).json"
  "${gentrack[@]}" eval tracker --ckpt "$ckpt" --split "$validation" --json > "$file.tmp"
  mv "$file.tmp" "$file"
  echo "$name|$ckpt|$file" >> "$list"
done
python3 - "$list" <<'PY'
import json, sys
rows = []
for line in open(sys.argv[1]):
    name, ckpt, path = line.rstrip("\n").split("|")
    s = json.load(open(path))["splits"]["tracker-validation"]
    rows.append((name, ckpt, s["sr_percent"], s["mpjpe_mm"]))
print("| tracker | checkpoint | validation SR (%) | validation MPJPE (mm) |")
print("|---|---|---|---|")
for name, ckpt, sr, mpjpe in rows:
    print(f"| {name} | {ckpt} | {sr:.1f} | {mpjpe:.1f} |")
best = max(rows, key=lambda r: (r[2], -r[3]))
print(f"\njudge: {best[0]} ({best[1]})")
PY
