#!/usr/bin/env bash
# Installs Mesa's lavapipe, a conformant Vulkan 1.3 driver that runs on the CPU, and the Vulkan loader, so that
# `--features wgpu` builds can be tested on a machine without a GPU (CI runs the wgpu tests on it). Does nothing
# when the driver is already there. Uses apt-get as root (as on the project's machines), or through sudo.
set -euo pipefail
if [ -e /usr/share/vulkan/icd.d/lvp_icd.x86_64.json ] && ldconfig -p | grep -q 'libvulkan\.so\.1'; then
  exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1; then
  SUDO=sudo
fi
echo "install-lavapipe: installing mesa-vulkan-drivers and libvulkan1 (apt-get)" >&2
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1 >/dev/null
