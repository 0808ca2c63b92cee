#!/usr/bin/env bash
# The ablation table of the paper (Table 3): evaluates every variant config of CONFIG_DIR
# (configs/ablation/*.yaml) with defom_eval and assembles one markdown table with the columns
#   variant | CCE | CFE | DI | SU | trainable params (M) | time 960x540 (s) | <dataset metric>...
# A thin wrapper of `defom_eval --sweep` (src/eval/sweep.h), which does the work in-process.
#
# Usage:
#   scripts/ablation.sh CONFIG_DIR (--ckpt-dir DIR | --fill-deterministic) [--dataset NAME]...
#                       [--out table.md] [--json sweep.json] [--time-960x540] [other flags]
#
#   --ckpt-dir DIR        checkpoint per variant: DIR/<variant>.pth (variant = config file stem)
#   --fill-deterministic  deterministic weights instead (parameter counts, smoke tests)
#   --dataset NAME        things | kitti12 | kitti15 | middlebury | eth3d, repeatable
#                         (default: each variant's eval.datasets)
#   --out FILE            write the markdown table here (JSON beside it: FILE with .json)
#   --json FILE           every variant's numbers (rewritten after each variant)
#   --time-960x540        also time one 960x540 forward per variant (slow on CPU)
# Any other flag goes to defom_eval unchanged (e.g. --root DIR, --res full, --limit 10,
# --iters 8, --set data.roots.kitti15=/data/KITTI15, --threads 2).
# The binary: $DEFOM_EVAL if set, else build/defom_eval beside this script's checkout.
set -euo pipefail

usage() { sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'; }

if [[ $# -lt 1 || "$1" == "-h" || "$1" == "--help" ]]; then
  usage
  [[ $# -ge 1 ]] && exit 0 || exit 2
fi

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
bin="${DEFOM_EVAL:-$here/../build/defom_eval}"
if [[ ! -x "$bin" ]]; then
  echo "ablation.sh: $bin not found or not executable (build it: cmake --build build" \
       "--target defom_eval, or set DEFOM_EVAL)" >&2
  exit 2
fi

config_dir="$1"
shift
if [[ ! -d "$config_dir" ]]; then
  echo "ablation.sh: config folder not found: $config_dir" >&2
  exit 2
fi

args=()
out=""
json=""
weights=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --out)
      [[ $# -ge 2 ]] || { echo "ablation.sh: --out needs a file" >&2; exit 2; }
      out="$2"; shift 2 ;;
    --out=*)
      out="${1#--out=}"; shift ;;
    --json)
      [[ $# -ge 2 ]] || { echo "ablation.sh: --json needs a file" >&2; exit 2; }
      json="$2"; shift 2 ;;
    --json=*)
      json="${1#--json=}"; shift ;;
    --ckpt-dir|--ckpt-dir=*|--fill-deterministic)
      weights=$((weights + 1)); args+=("$1"); shift ;;
    *)
      args+=("$1"); shift ;;
  esac
done
if [[ $weights -ne 1 ]]; then
  echo "ablation.sh: give exactly one of --ckpt-dir DIR or --fill-deterministic" >&2
  exit 2
fi
if [[ -n "$out" ]]; then
  mkdir -p "$(dirname "$out")"
  args+=(--table "$out")
  [[ -n "$json" ]] || json="${out%.md}.json"
fi
if [[ -n "$json" ]]; then
  mkdir -p "$(dirname "$json")"
  args+=(--json "$json")
fi

exec "$bin" --sweep "$config_dir" "${args[@]}"
