#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Installs every Debian 12 package the project needs. Idempotent: prints nothing and exits 0 when
# all are present. Runs apt-get as root, or through sudo otherwise.
set -euo pipefail

packages=(
  build-essential cmake pkg-config git
  # LibTorch links the generic reference BLAS unless OpenBLAS is installed: GEMMs are ~30x slower
  # without it, so the two always go together.
  libtorch-dev libopenblas0-pthread
  # Gloo's headers: LibTorch's c10d process groups for data-parallel training (src/train/distributed)
  libgloo-dev
  zlib1g-dev libpng-dev libjpeg-dev libopenexr-dev
  # the EXIF orientation of photos (phone cameras store portrait photos turned)
  libexif-dev
  # npz containers (zip, zip64, CRC) and OBJ/MTL furniture models
  libzip-dev libtinyobjloader-dev
  nlohmann-json3-dev libcli11-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  # Google Highway: the portable SIMD kernels of the sparse convolution (one source, dispatched
  # at run time to AVX2, AVX-512, NEON/SVE or scalar code)
  libhwy-dev
  # Furniture models (OBJ + MTL + textures in .sh3f zips) for `panoptic3d synth`, and Sweet Home
  # 3D itself, whose jar holds its default catalog of ~100 more models (a Java runtime comes with
  # it; the generator only reads the jar as a zip)
  sweethome3d-furniture sweethome3d
  # Intel Embree: ray casting of the generator's path tracer
  libembree-dev
  # libFuzzer targets (make fuzz)
  clang libclang-rt-14-dev
  # the viewer's browser test (headless, driven by playwright-core)
  chromium
  # JSON in shell scripts (scripts/ablation_2d.sh's table)
  jq
)
# The viewer embeds three.js from npm: Node.js and npm from Debian unless a node is already there.
command -v node >/dev/null 2>&1 || packages+=(nodejs npm)

here=$(cd "$(dirname "$0")/.." && pwd)

# npm packages of the viewer (three.js, playwright-core), pinned by viewer/package-lock.json.
install_npm_packages() {
  local dir="$here/viewer"
  if [[ ! -f "$dir/node_modules/.package-lock.json" || "$dir/package-lock.json" -nt "$dir/node_modules/.package-lock.json" ]]; then
    echo "setup: npm ci in viewer/"
    (cd "$dir" && npm ci --no-audit --no-fund --loglevel=error >/dev/null)
  fi
}

missing=()
for p in "${packages[@]}"; do
  status=$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true)
  [[ "$status" == "install ok installed" ]] || missing+=("$p")
done
if [[ ${#missing[@]} -eq 0 ]]; then
  install_npm_packages
  exit 0
fi

echo "setup: installing ${missing[*]}"
if [[ $(id -u) -eq 0 ]]; then sudo=(); else sudo=(sudo); fi
export DEBIAN_FRONTEND=noninteractive
"${sudo[@]}" apt-get update -qq
"${sudo[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
install_npm_packages
echo "setup: done"
