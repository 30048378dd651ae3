#!/usr/bin/env bash
# Joins a running set from another host: builds the set's binaries here, then runs
# `gentrack join`, which starts a spoke bridge to the hub (zenoh over TCP) and this host's actors.
# On the hub, the set's config has `[bridge] listen = "tcp/0.0.0.0:7447"`; here the same config
# with this host's paths (run_dir, library), and ids past the hub's actors:
#   bash deploy/join.sh --config deploy/tracker.toml --hub tcp/<hub address>:7447 --first-id 2 [--actors N]
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --workspace --bins --quiet
target_dir="${CARGO_TARGET_DIR:-target}"
exec "$target_dir/debug/gentrack" join "$@"
