#!/usr/bin/env bash
# Installs the Debian 12 packages cullnet needs to build, test and run its demo.
# Idempotent; run as root (or through sudo). Everything comes from Debian's archive.
set -euo pipefail

packages=(
  build-essential cmake git pkg-config
  libeigen3-dev
  libopencv-core-dev libopencv-imgcodecs-dev
  libassimp-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  nlohmann-json3-dev libnanoflann-dev libcli11-dev
  libopenmpi-dev openmpi-bin
  glmark2-data
  # The fuzz and ThreadSanitizer builds of scripts/test.sh (docs/robustness.md): clang 14,
  # its sanitizer and libFuzzer runtimes, and LLVM's OpenMP runtime with libarcher, which
  # tells ThreadSanitizer about OpenMP's synchronisation (libgomp cannot).
  clang libclang-rt-14-dev libomp-14-dev
  # scripts/format.sh, which scripts/test.sh runs first.
  clang-format
  # Photographs for synth/train-kpn --backgrounds (the paper uses SUN397 / PASCAL VOC, which
  # Debian does not ship): mate-backgrounds' nature/ folder is 12 photos; the Plasma
  # wallpapers add about 10 more photos among drawn art.
  mate-backgrounds plasma-workspace-wallpapers
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#packages[@]} packages already installed"
  exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
echo "install-deps: installing ${missing[*]}"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
