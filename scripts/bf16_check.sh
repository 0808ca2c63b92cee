#!/usr/bin/env bash
# bf16 training against fp32 from the same weights and data (configs/bf16_check.yaml): the
# quickstart's trained baseline fine-tuned for 80 steps per run, in fp32 with several seeds (their
# spread is the run-to-run spread) and in bf16 (the first bf16 seed sees the same batches as the
# fp32 run with that seed). Every run is scored on the synthetic TEST split in fp32 (what the fp32
# master weights learned); the bf16 runs also in bf16 (end to end). Prints a markdown table.
# Usage: scripts/bf16_check.sh [--fp32-seeds "1234 1 2 3 4 5 6 7"] [--bf16-seeds "1234"]
# (eight fp32 seeds by default: three gave a fifth of their spread on an AVX-512 host, 2026-12-24)
# Needs a finished scripts/quickstart.sh (datasets/Synthetic, checkpoints/quickstart/quickstart.pth).
# Re-running resumes unfinished runs and skips finished ones. Without AVX-512 (F/BW/VL/DQ) bf16
# runs on LibTorch's reference kernels and takes many times as long as fp32.
set -euo pipefail
cd "$(dirname "$0")/.."
FP32_SEEDS="1234 1 2 3 4 5 6 7"
BF16_SEEDS="1234"
while [ $# -gt 0 ]; do
  case "$1" in
    --fp32-seeds | --bf16-seeds)
      LIST="${2:-}"
      [ -n "${LIST// /}" ] || { echo "bf16_check: $1 needs a list of seeds, e.g. $1 \"1234 1\"" >&2; exit 2; }
      if [ "$1" = --fp32-seeds ]; then FP32_SEEDS="$LIST"; else BF16_SEEDS="$LIST"; fi
      shift ;;
    *) echo "bf16_check: unknown argument '$1' (usage: scripts/bf16_check.sh [--fp32-seeds \"S ...\"] [--bf16-seeds \"S ...\"])" >&2; exit 2 ;;
  esac
  shift
done
for S in $FP32_SEEDS $BF16_SEEDS; do
  [[ "$S" =~ ^[0-9]+$ ]] || { echo "bf16_check: seed '$S' is not a non-negative integer" >&2; exit 2; }
done
# Each bf16 run is compared with the fp32 run of its seed (the same batches).
for S in $BF16_SEEDS; do
  [[ " $(echo $FP32_SEEDS) " == *" $S "* ]] ||
    { echo "bf16_check: bf16 seed $S is not among the fp32 seeds ($FP32_SEEDS): its fp32 pair is needed" >&2; exit 2; }
done
CONFIG=configs/bf16_check.yaml
BIN=./build
START=checkpoints/quickstart/quickstart.pth
DATA=datasets/Synthetic
for F in "$START" "$DATA/defom_synth.json" "$BIN/defom_train" "$BIN/defom_eval"; do
  [ -e "$F" ] || { echo "bf16_check: $F is missing: run scripts/quickstart.sh first" >&2; exit 1; }
done
OUT=results/bf16_check
mkdir -p "$OUT"

# train PRECISION SEED: one fine-tuning run (resumed if interrupted, skipped if finished).
train() {
  local name="bf16_check_$1_s$2"
  local ck="checkpoints/$name"
  if [ ! -f "$ck/$name.pth" ]; then
    local resume=""
    [ -f "$ck/latest.pth" ] && resume="--resume"
    echo "== training $name" >&2
    $BIN/defom_train --config "$CONFIG" --set data.roots.sceneflow="$DATA" --set train.name="$name" \
      --set train.seed="$2" --set model.precision="$1" --no-validation $resume >&2
  fi
}

# score TRAINED SEED SCORED: the run trained in TRAINED with SEED scored on the TEST split in
# SCORED (the JSON and log kept in $OUT); appends its table row and sets EPE. Not run in a
# subshell, so that a failure stops the script.
ROWS=()
score() {
  local name="bf16_check_$1_s$2"
  local log="$OUT/${name}_eval_$3.log" json="$OUT/${name}_eval_$3.json"
  if [ ! -f "$json" ]; then
    echo "== scoring $name in $3" >&2
    $BIN/defom_eval --config "$CONFIG" --set data.roots.sceneflow="$DATA" --set model.precision="$3" \
      --ckpt "checkpoints/$name/$name.pth" --dataset things --json "$json.tmp" > "$log" 2>&1 ||
      { echo "bf16_check: defom_eval failed, see $log" >&2; exit 1; }
    mv "$json.tmp" "$json"
  fi
  local epe b1 b2 b3
  read -r epe b1 b2 b3 <<< "$(grep '^| FlyingThings' "$log" | awk -F'|' '{gsub(/ /, ""); print $5, $7, $8, $9}')"
  [ -n "$b3" ] || { echo "bf16_check: no FlyingThings row in $log" >&2; exit 1; }
  ROWS+=("| $1 | $2 | $3 | $epe | $b1 | $b2 | $b3 |")
  EPE=$epe
}

declare -A FP32_EPE BF16_EPE
for S in $FP32_SEEDS; do
  train fp32 "$S"
  score fp32 "$S" fp32
  FP32_EPE[$S]=$EPE
done
for S in $BF16_SEEDS; do
  train bf16 "$S"
  score bf16 "$S" fp32
  BF16_EPE[$S]=$EPE
  score bf16 "$S" bf16
done

# The spread is the range of the fp32 seeds' EPEs; a bf16 run is within it when it differs from
# the fp32 run of its seed by no more than that range.
SPREAD=$(printf '%s\n' "${FP32_EPE[@]}" | sort -g | awk 'NR == 1 {lo = $1} {hi = $1} END {print hi - lo}')
{
  echo "| trained in | seed | scored in | TEST EPE | Bad1 % | Bad2 % | Bad3 % |"
  echo "|---|---:|---|---:|---:|---:|---:|"
  printf '%s\n' "${ROWS[@]}"
  echo
  echo "fp32 run-to-run spread (the range over $(echo $FP32_SEEDS | wc -w) seeds): $SPREAD EPE"
  for S in $BF16_SEEDS; do
    awk -v s="$S" -v b="${BF16_EPE[$S]}" -v f="${FP32_EPE[$S]}" -v r="$SPREAD" 'BEGIN {
      d = b - f; if (d < 0) d = -d
      printf "bf16 seed %s: EPE %s, %.3f from the fp32 run of its seed (%s): %s the fp32 spread\n",
        s, b, d, f, (d <= r) ? "within" : "OUTSIDE" }'
  done
} | tee "$OUT/summary.md"
