#!/usr/bin/env bash
# A set on two hosts, on this one machine: two network namespaces joined by a veth pair, each
# with its own shared memory (tmpfs on /dev/shm and /tmp/iceoryx2), so the only way between them
# is the zenoh link, as between two machines. Needs unprivileged user namespaces (unshare -r).
#   bash deploy/two-hosts.sh --hub-config H.toml --spoke-config S.toml [--hub-actors 1] [--spoke-actors 1]
# H.toml has `[bridge] listen = "tcp/10.77.0.1:7447"`; S.toml is the same set with its own
# run_dir. Prints the hub's run summary (JSON) on stdout; the spoke's join summary goes to
# <S's run_dir>/join.json. GENTRACK points at the gentrack binary (default target/debug/gentrack).
set -euo pipefail
hub_actors=1 spoke_actors=1 hub_config="" spoke_config=""
while [ $# -gt 0 ]; do
  case "$1" in
    --hub-config) hub_config="$2"; shift 2 ;;
    --spoke-config) spoke_config="$2"; shift 2 ;;
    --hub-actors) hub_actors="$2"; shift 2 ;;
    --spoke-actors) spoke_actors="$2"; shift 2 ;;
    *) echo "two-hosts.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
[ -n "$hub_config" ] && [ -n "$spoke_config" ] || { echo "two-hosts.sh: --hub-config and --spoke-config are required" >&2; exit 2; }
gentrack="$(realpath "${GENTRACK:-target/debug/gentrack}")"
if [ "${GENTRACK_TWO_HOSTS:-}" != hub ]; then
  exec unshare --user --map-root-user --net --mount --propagation private \
    env GENTRACK_TWO_HOSTS=hub GENTRACK="$gentrack" bash "$0" --hub-config "$hub_config" \
    --spoke-config "$spoke_config" --hub-actors "$hub_actors" --spoke-actors "$spoke_actors"
fi
private_shm() {
  mount -t tmpfs tmpfs /dev/shm
  mkdir -p /tmp/iceoryx2 && mount -t tmpfs tmpfs /tmp/iceoryx2
}
# Host A: the hub.
private_shm
ip link set lo up
ip link add hub0 type veth peer name spoke0
ip addr add 10.77.0.1/24 dev hub0
ip link set hub0 up
spoke_run="$(sed -n 's/^run_dir *= *"\(.*\)"/\1/p' "$spoke_config" | head -1)"
mkdir -p "$spoke_run"
# Host B: the spoke, in a namespace of its own; it waits for its end of the cable.
unshare --net --mount --propagation private bash -c '
  set -euo pipefail
  while ! ip link show spoke0 >/dev/null 2>&1; do sleep 0.1; done
  ip link set lo up
  ip addr add 10.77.0.2/24 dev spoke0
  ip link set spoke0 up
  mount -t tmpfs tmpfs /dev/shm
  mkdir -p /tmp/iceoryx2 && mount -t tmpfs tmpfs /tmp/iceoryx2
  exec "$0" join --config "$1" --hub tcp/10.77.0.1:7447 --first-id "$2" --actors "$3" --json > "$4/join.json"
' "$gentrack" "$spoke_config" "$hub_actors" "$spoke_actors" "$spoke_run" &
spoke=$!
while [ "$(readlink /proc/$spoke/ns/net)" = "$(readlink /proc/$$/ns/net)" ]; do sleep 0.05; done
ip link set spoke0 netns "$spoke"
status=0
"$gentrack" launch --config "$hub_config" --actors "$hub_actors" --json || status=$?
wait "$spoke" || status=$?
exit "$status"
