#!/usr/bin/env bash
# Data-parallel training with N defom_train processes on this machine, launched as torchrun
# would (RANK, WORLD_SIZE, LOCAL_RANK, LOCAL_WORLD_SIZE, MASTER_ADDR, MASTER_PORT), over
# LibTorch's c10d Gloo backend. train.batch_size in CONFIG is the global batch (divided over
# all ranks); rank 0 alone logs and writes checkpoints.
#
# Usage: scripts/train_dist.sh N CONFIG [defom_train arguments...]
#   scripts/train_dist.sh 2 configs/quickstart.yaml
#   scripts/train_dist.sh 2 configs/quickstart.yaml --resume
# Environment:
#   MASTER_ADDR, MASTER_PORT  rendezvous at rank 0's machine (default 127.0.0.1:29500)
#   NNODES, NODE_RANK         machines in the run and this one's index (default 1, 0): global
#                             ranks are NODE_RANK*N .. NODE_RANK*N+N-1 of NNODES*N
#   THREADS                   intra-op threads per process (default: defom_train gives each of
#                             the LOCAL_WORLD_SIZE processes cores / N, at least 1)
#   DEFOM_TRAIN               the binary (default: build/defom_train beside this script)
# Exit status: 0 when every rank finished; otherwise the first failing rank's status (the
# others stop on their own when a peer is lost; stragglers are killed after GRACE seconds).
set -euo pipefail

if [ $# -lt 2 ] || ! [[ "$1" =~ ^[1-9][0-9]*$ ]]; then
  sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//' >&2
  exit 2
fi
N=$1
CONFIG=$2
shift 2

HERE="$(cd "$(dirname "$0")/.." && pwd)"
BIN=${DEFOM_TRAIN:-$HERE/build/defom_train}
[ -x "$BIN" ] || { echo "train_dist.sh: no executable $BIN (build first, or set DEFOM_TRAIN)" >&2; exit 2; }
NNODES=${NNODES:-1}
NODE_RANK=${NODE_RANK:-0}
export MASTER_ADDR=${MASTER_ADDR:-127.0.0.1}
export MASTER_PORT=${MASTER_PORT:-29500}
export WORLD_SIZE=$((NNODES * N))
export LOCAL_WORLD_SIZE=$N
CORES=$(nproc 2>/dev/null || echo 1)
THREAD_ARGS=()
[ -n "${THREADS:-}" ] && THREAD_ARGS=(--threads "$THREADS")
GRACE=${GRACE:-60}

echo "train_dist.sh: ranks $((NODE_RANK * N))..$((NODE_RANK * N + N - 1)) of $WORLD_SIZE," \
  "${THREADS:-$((CORES / N > 0 ? CORES / N : 1))} threads each, rendezvous at $MASTER_ADDR:$MASTER_PORT" >&2

pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
}
trap 'cleanup; exit 130' INT TERM

for ((i = 0; i < N; i++)); do
  RANK=$((NODE_RANK * N + i)) LOCAL_RANK=$i \
    "$BIN" --config "$CONFIG" "${THREAD_ARGS[@]}" "$@" &
  pids+=($!)
done

# Poll (bash reaps its children as they exit and keeps their status for `wait PID`).
status=0
deadline=""
finished=()
while :; do
  running=0
  for idx in "${!pids[@]}"; do
    [ -n "${finished[$idx]:-}" ] && continue
    p=${pids[$idx]}
    if kill -0 "$p" 2>/dev/null; then
      running=1
      continue
    fi
    rc=0
    wait "$p" || rc=$?
    finished[$idx]=1
    if [ "$rc" -ne 0 ] && [ "$status" -eq 0 ]; then
      status=$rc
      deadline=$((SECONDS + GRACE))
      echo "train_dist.sh: rank $((NODE_RANK * N + idx)) exited with status $rc;" \
        "waiting up to ${GRACE}s for the others" >&2
    fi
  done
  [ "$running" -eq 0 ] && break
  if [ -n "$deadline" ] && [ "$SECONDS" -ge "$deadline" ]; then
    echo "train_dist.sh: killing the ranks still running" >&2
    for p in "${pids[@]}"; do kill -9 "$p" 2>/dev/null || true; done
  fi
  sleep 1
done
exit "$status"
