#!/usr/bin/env bash
# Installs every Debian package defom needs. Idempotent; runs as root (no sudo) or via sudo.
# Usage: scripts/setup.sh [--dev] [--fuzz]
#   --dev   adds python3-torch for scripts/make_*_fixtures.py
#   --fuzz  adds clang and its libFuzzer/sanitizer runtime for scripts/fuzz.sh
set -euo pipefail

PACKAGES=(
  build-essential cmake ninja-build ccache pkg-config git iproute2
  libtorch-dev libopenblas0-openmp libgloo-dev
  libopencv-dev opencv-doc
  libyaml-cpp-dev libcli11-dev nlohmann-json3-dev libspdlog-dev
  libgtest-dev libgmock-dev libbenchmark-dev
)
for arg in "$@"; do
  case "$arg" in
    # Only the scripts that regenerate committed test fixtures need Python with torch.
    --dev) PACKAGES+=(python3-torch python3-numpy) ;;
    # Only the fuzz harnesses (fuzz/, scripts/fuzz.sh) need clang; CI builds with gcc.
    --fuzz) PACKAGES+=(clang libclang-rt-14-dev) ;;
    *) echo "setup.sh: unknown option '$arg' (use --dev and/or --fuzz)" >&2; exit 2 ;;
  esac
done

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  command -v sudo >/dev/null 2>&1 || { echo "setup.sh: run as root or install sudo" >&2; exit 1; }
  SUDO="sudo"
fi

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup.sh: all ${#PACKAGES[@]} packages already installed"
  exit 0
fi

echo "setup.sh: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y --no-install-recommends "${missing[@]}"
