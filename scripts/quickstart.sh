#!/usr/bin/env bash
# Set-up, build, then the embedded default end to end (docs/getting-started.md):
#   1. defom_synth   a synthetic stereo set with exact ground truth (datasets/Synthetic)
#   2. defom_train   configs/quickstart.yaml: the paper's baseline variant (its log prints the rate and an ETA)
#   3. defom_demo    untrained vs trained on the synthetic TEST split and on opencv-doc's Aloe pair
#                    (quarter resolution) beside OpenCV's StereoSGBM; PNGs in results/quickstart/
#   4. defom_eval    both checkpoints on the synthetic TEST split: the table's numbers again
# Usage: scripts/quickstart.sh [--full] [--steps N]
#   --full     the full DEFOM model; needs checkpoints/depth_anything_v2_vits.pth
#   --steps N  train N steps instead of the config's 800 (a slower machine, a quick look)
# Re-running resumes or skips finished steps.
set -euo pipefail
cd "$(dirname "$0")/.."
CONFIG=configs/quickstart.yaml
RUN=quickstart
STEPS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --full) CONFIG=configs/quickstart_full.yaml; RUN=quickstart_full ;;
    --steps)
      [[ "${2:-}" =~ ^[1-9][0-9]*$ ]] || { echo "quickstart: --steps needs a positive number" >&2; exit 2; }
      STEPS=(--set train.num_steps="$2"); shift ;;
    *) echo "quickstart: unknown argument '$1' (usage: scripts/quickstart.sh [--full] [--steps N])" >&2; exit 2 ;;
  esac
  shift
done
if [ "$RUN" = quickstart_full ] && [ ! -f checkpoints/depth_anything_v2_vits.pth ]; then
  echo "quickstart: --full needs checkpoints/depth_anything_v2_vits.pth (Depth Anything V2 ViT-S weights)" >&2
  exit 1
fi
bash scripts/setup.sh
bash scripts/build.sh
BIN=./build
DATA=datasets/Synthetic
OUT=results/$RUN

# Near scenes: each scene's disparities raised by up to 16 px, all below 32 (the range that the
# baseline learns within the 800 steps; docs/sweeps.md compares ranges).
# A set made with other options is made again: defom_synth --check compares the set's
# defom_synth.json with these options.
SYNTH=(--out "$DATA" --train 400 --test 40 --size 96x192 --max-disp 32 --disp-shift 16 --seed 0)
if ! WHY=$($BIN/defom_synth "${SYNTH[@]}" --check); then
  OVERWRITE=""
  [ -f "$DATA/defom_synth.json" ] && OVERWRITE="--overwrite"
  echo "== generating the synthetic set in $DATA (${WHY#defom_synth: })"
  $BIN/defom_synth "${SYNTH[@]}" $OVERWRITE
  # A run trained on the earlier set is kept, not resumed or reused.
  for D in checkpoints/quickstart checkpoints/quickstart_full; do
    if [ -d "$D" ]; then
      KEPT="$D.before-$(date +%Y%m%d-%H%M%S)"
      echo "== the earlier run in $D was trained on another set: moved to $KEPT"
      mv "$D" "$KEPT"
    fi
  done
fi

CK=checkpoints/$RUN
if [ ! -f "$CK/$RUN.pth" ]; then
  RESUME=""
  [ -f "$CK/latest.pth" ] && RESUME="--resume"
  echo "== training ($CONFIG)"
  $BIN/defom_train --config "$CONFIG" --set data.roots.sceneflow="$DATA" "${STEPS[@]}" --no-validation $RESUME
fi

echo "== untrained vs trained"
$BIN/defom_demo --config "$CONFIG" --set data.roots.sceneflow="$DATA" \
  --ckpt "$CK/initial.pth" --name untrained --ckpt "$CK/$RUN.pth" --name trained --out "$OUT"

echo "== both checkpoints through defom_eval (the same synthetic numbers as the table above)"
for NAME in untrained trained; do
  W="$CK/$RUN.pth"
  [ "$NAME" = untrained ] && W="$CK/initial.pth"
  echo "-- $NAME ($W)"
  $BIN/defom_eval --config "$CONFIG" --set data.roots.sceneflow="$DATA" --ckpt "$W" \
    --dataset things --json "$OUT/eval_$NAME.json" | grep -E '^(Validation|\|)'
done
echo "quickstart: done. Pictures: $OUT/aloeL_*.png"
