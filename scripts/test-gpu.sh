#!/usr/bin/env bash
# The network tests (model, penalty, policy) on burn's wgpu backend
# (`--features gpu`). On a machine with no GPU device node (/dev/dri/render*,
# /dev/nvidia*) they run on Mesa's lavapipe, a Vulkan device on the CPU,
# installed on Debian when missing (mesa-vulkan-drivers and libvulkan1;
# 25.0.7 from bookworm-backports passes, Debian 12's own 22.3 was not tried
# with these shaders); with a GPU, wgpu picks its adapter. VK_ICD_FILENAMES,
# when set, picks the driver instead. On lavapipe the tests take 4–11
# minutes on 2 cores. Uses its own target directory (target/gpu), since the
# feature rebuilds burn.
set -euo pipefail
cd "$(dirname "$0")/.."

sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
if [ -z "${VK_ICD_FILENAMES:-}" ] && ! ls /dev/dri/render* /dev/nvidia[0-9]* >/dev/null 2>&1; then
    icd=$(ls /usr/share/vulkan/icd.d/lvp_icd*.json 2>/dev/null | head -1 || true)
    if [ -z "$icd" ]; then
        echo "test-gpu: installing mesa-vulkan-drivers libvulkan1 (lavapipe)" >&2
        $sudo apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
        icd=$(ls /usr/share/vulkan/icd.d/lvp_icd*.json | head -1)
    fi
    export VK_ICD_FILENAMES="$icd"
fi
# The Vulkan loader wants a runtime directory; a headless machine may have none.
if [ -z "${XDG_RUNTIME_DIR:-}" ] || [ ! -d "$XDG_RUNTIME_DIR" ]; then
    export XDG_RUNTIME_DIR="$(mktemp -d)"
fi
echo "test-gpu: Vulkan driver ${VK_ICD_FILENAMES:-(wgpu picks the adapter)}" >&2
CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/gpu}" \
    cargo test --locked --lib --features gpu -- model:: penalty:: policy::
