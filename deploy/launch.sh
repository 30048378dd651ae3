#!/usr/bin/env bash
# Starts a GenTrack service set from one config file: builds the set's binaries, then runs
# `gentrack launch`, which checks the config, cleans stale shared memory and becomes the
# coordinator (so Ctrl-C or SIGTERM to this script stops the whole set cleanly).
#   bash deploy/launch.sh --config deploy/tracker.toml [--actors N] [--json]
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --workspace --bins --quiet
target_dir="${CARGO_TARGET_DIR:-target}"
exec "$target_dir/debug/gentrack" launch "$@"
