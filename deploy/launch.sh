#!/usr/bin/env bash
# Starts a GenTrack service set from one config file: builds the set's binaries, checks the
# config, then runs `gentrack launch` (which cleans stale shared memory and becomes the
# coordinator) with the monitor's log lines beside it. A loop config ends with the report
# (`gentrack report <run_dir>`). Ctrl-C or SIGTERM stops the whole set cleanly.
#   bash deploy/launch.sh [--config deploy/loop.toml] [--actors N] [--json]
set -euo pipefail
cd "$(dirname "$0")/.."
args=("$@")
config=deploy/loop.toml
for ((i = 0; i < ${#args[@]}; i++)); do
  if [ "${args[$i]}" = "--config" ] && [ $((i + 1)) -lt ${#args[@]} ]; then config="${args[$((i + 1))]}"; fi
done
if ! printf '%s\n' "${args[@]+"${args[@]}"}" | grep -qx -- --config; then args+=(--config "$config"); fi
cargo build --workspace --bins --quiet
target_dir="${CARGO_TARGET_DIR:-target}"
gentrack="$target_dir/debug/gentrack"
# The loops' fixed executor of the generator's validation samples (loop.validation_tracker), the
# report's too: holosoma's released policy, imported from the set-up's wheel.
executor=data/trackers/released.safetensors
if [ ! -f "$executor" ]; then "$gentrack" tracker import --out "$executor" >&2; fi
check="$("$gentrack" launch --config "$config" --check)"
field() { python3 -c "import json,sys; v=json.loads(sys.argv[1])[sys.argv[2]]; print('' if v is None else v)" "$check" "$1"; }
set_name="$(field set)" run_dir="$(field run_dir)" is_loop="$(field loop)"
"$gentrack" launch "${args[@]}" &
set_pid=$!
trap 'kill -TERM "$set_pid" 2>/dev/null || true' INT TERM
# The monitor attaches once the set is up, prints a line every few seconds to stderr, and
# detaches when the set shuts down.
(sleep 2 && exec "$gentrack" monitor --set "$set_name" --log >&2) &
monitor_pid=$!
status=0
wait "$set_pid" || status=$?
# A signal interrupts the first wait; the set is stopping: wait for it to finish.
while kill -0 "$set_pid" 2>/dev/null; do wait "$set_pid" || status=$?; done
kill "$monitor_pid" 2>/dev/null || true
wait "$monitor_pid" 2>/dev/null || true
if [ "$status" -eq 0 ] && [ "$is_loop" = "True" ]; then
  "$gentrack" report --evaluate "$run_dir" >&2
fi
exit "$status"
