#!/bin/sh
# The emulated arm, the daemon and the CLI together in a private network namespace.
#
#   tools/netns_session.sh                 a shell in the namespace, emulator and daemon running
#   tools/netns_session.sh --tour          a scripted tour (status, position, force, watch, a
#                                          dashboard recording, stop), then exit; non-zero if a step fails
#   tools/netns_session.sh -- CMD [ARG...] run CMD in the namespace with both running, then exit
#   options: --profile soft|paper-hardware (the emulator's physics, default soft)
#            --keep DIR                    write the logs and recordings to DIR (default: a new temp dir,
#                                          removed after `-- CMD`, kept after the tour and the shell)
#
# Why a namespace: `hpfc sim` (the emulator) and `hpfc daemon` are two processes, so they need a
# bus between them. Without vcan in the kernel that bus is python-can's udp_multicast, which
# must never reach a real network: inside `unshare -n` the only interface is lo, with
# multicast on and a route for 224.0.0.0/4. As root this uses `unshare -n`; as a user
# `unshare -rn` (an unprivileged user namespace), so no sudo is needed. The daemon's command
# socket is a Unix socket in HPFC_RUNTIME_DIR: a client outside the namespace reaches it too
# (path sockets are not bound to a network namespace), e.g. the dashboard in another terminal:
#   HPFC_RUNTIME_DIR=<the dir printed> .venv/bin/hpfc dashboard --serve-web
# Exit codes: 0 ok; 2 bad option; 5 the emulator or daemon did not come up; else the failing
# step's own code.
set -eu

here=$(cd "$(dirname "$0")/.." && pwd)
if [ -x "$here/.venv/bin/hpfc" ]; then HPFC="$here/.venv/bin/hpfc"; else HPFC=hpfc; fi

if [ "${HPFC_IN_NETNS:-}" != 1 ]; then  # outer half: make the namespace, run the inner half
  for a in "$@"; do
    case "$a" in --) break ;; -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;; esac
  done
  if [ "$(id -u)" = 0 ]; then flags=-n; else flags=-rn; fi
  HPFC_IN_NETNS=1 exec unshare $flags --kill-child=SIGTERM sh "$0" "$@"
fi

# inner half, in the namespace; a session started from inside this one makes its own
unset HPFC_IN_NETNS
mode=shell profile=soft dir=""
while [ $# -gt 0 ]; do
  case "$1" in
    --tour) mode=tour ;;
    --profile) shift; profile=${1:?--profile needs soft or paper-hardware} ;;
    --keep) shift; dir=${1:?--keep needs a directory} ;;
    --) shift; mode=command; break ;;
    *) echo "netns_session: unknown option $1; accepted: --tour, --profile P, --keep DIR, -- CMD" >&2; exit 2 ;;
  esac
  shift
done
case "$profile" in soft|paper-hardware) ;; *) echo "netns_session: --profile $profile; accepted: soft, paper-hardware" >&2; exit 2 ;; esac
if [ "$mode" = command ] && [ $# -eq 0 ]; then echo "netns_session: -- needs a command" >&2; exit 2; fi

ip link set lo up
ip link set lo multicast on
ip route replace 224.0.0.0/4 dev lo

made_dir=""
if [ -z "$dir" ]; then dir=$(mktemp -d /tmp/hpfc-session.XXXXXX); made_dir=1; fi
mkdir -p "$dir"
chmod 700 "$dir"
export HPFC_RUNTIME_DIR="$dir"
echo "netns_session: logs, socket and recordings in $dir"

stop_child() {  # stop_child PID SECONDS: SIGTERM, wait up to SECONDS, then SIGKILL
  [ -n "$1" ] || return 0
  kill -TERM "$1" 2>/dev/null || return 0
  i=0
  while kill -0 "$1" 2>/dev/null && [ $i -lt $(($2 * 10)) ]; do sleep 0.1; i=$((i + 1)); done
  kill -KILL "$1" 2>/dev/null || true
}

cleanup() {
  stop_child "$daemon" 10  # the daemon first: it disables the drives while the emulator answers
  stop_child "$sim" 5
  # `-- CMD` leaves nothing behind; the tour and the shell keep their logs and recordings
  if [ "$mode" = command ] && [ -n "$made_dir" ]; then rm -rf "$dir"; fi
}

sim="" daemon=""
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM HUP

"$HPFC" sim --interface udp_multicast --profile "$profile" >"$dir/sim.log" 2>&1 &
sim=$!
# limits as `hpfc daemon --sim` relaxes them: here the emulator and the daemon share a desktop's
# scheduler, with no real-time priority; on the real arm service.yaml's limits stand
"$HPFC" daemon --interface udp_multicast --overrun-limit 1000 --missing-cycles 50 --missed-limit 100000 \
  >"$dir/daemon.log" 2>&1 &
daemon=$!

# the daemon answers `status` once the bus is up (bounded: 45 tries of at most 3 s each)
i=0
until "$HPFC" status --timeout 2 >/dev/null 2>&1; do
  i=$((i + 1))
  if ! kill -0 "$daemon" 2>/dev/null || [ $i -ge 45 ]; then
    echo "netns_session: the daemon did not come up; its log ($dir/daemon.log) ends:" >&2
    tail -n 5 "$dir/daemon.log" >&2
    exit 5
  fi
  sleep 1
done
echo "netns_session: emulator (pid $sim) and daemon (pid $daemon) are up"

step() {  # print a command, run it; a failing step ends the tour with its code
  echo "\$ $*"
  "$@"
}

case "$mode" in
  tour)
    step "$HPFC" status
    step "$HPFC" position
    # force control starts from a settled position: the daemon says when it is not yet
    i=0
    until out=$("$HPFC" force on --fx 2 2>&1); do
      i=$((i + 1))
      case "$out" in *"not settled"*|*"mode is position"*) ;; *) echo "$out" >&2; exit 1 ;; esac
      [ $i -lt 60 ] || { echo "netns_session: the position did not settle in 30 s" >&2; exit 1; }
      sleep 0.5
    done
    echo "\$ $HPFC force on --fx 2"
    echo "$out"
    step "$HPFC" watch --seconds 2
    step "$HPFC" dashboard --save "$dir/run.rrd" --mcap "$dir/run.mcap" --seconds 3
    step "$HPFC" stop
    step "$HPFC" status
    echo "netns_session: the tour is done; recordings: $dir/run.rrd (rerun $dir/run.rrd) and $dir/run.mcap (Foxglove)"
    ;;
  command)
    "$@"
    ;;
  shell)
    echo "netns_session: a shell in the namespace; try: hpfc status, hpfc position, hpfc force on --fx 2,"
    echo "  hpfc watch, hpfc stop. From another terminal: HPFC_RUNTIME_DIR=$dir $HPFC dashboard --serve-web"
    echo "  Leave with exit: the daemon and the emulator stop with the shell."
    PATH="$(dirname "$HPFC"):$PATH" PS1="(hpfc netns) \$ " sh -i || true
    ;;
esac
