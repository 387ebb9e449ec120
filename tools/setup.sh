#!/usr/bin/env bash
# Makes sure this machine can run dino-sd's GPU work: a Vulkan loader (libvulkan1) and at least one
# Vulkan driver. Where either is missing on Debian or Ubuntu it installs the loader and Mesa's
# drivers (mesa-vulkan-drivers, which brings lavapipe, the CPU Vulkan driver) with apt-get, as root
# or through sudo. A machine that already has both (a GPU driver, or lavapipe) gets nothing
# installed. Idempotent; exits 0 when the machine is ready, non-zero with what to do otherwise.
# Used by the README's two commands and by .ci/run.
set -euo pipefail

have_icd() {
  local d
  for d in /usr/share/vulkan/icd.d /etc/vulkan/icd.d /usr/local/share/vulkan/icd.d; do
    ls "$d"/*.json >/dev/null 2>&1 && return 0
  done
  # A driver named explicitly (VK_ICD_FILENAMES / VK_DRIVER_FILES) counts when its file exists.
  local f
  for f in ${VK_ICD_FILENAMES//:/ } ${VK_DRIVER_FILES//:/ }; do
    [ -f "$f" ] && return 0
  done
  return 1
}
have_loader() {
  ldconfig -p 2>/dev/null | grep -q 'libvulkan.so.1' && return 0
  ls /usr/lib/*/libvulkan.so.1 /usr/lib/libvulkan.so.1 >/dev/null 2>&1
}

VK_ICD_FILENAMES="${VK_ICD_FILENAMES:-}"
VK_DRIVER_FILES="${VK_DRIVER_FILES:-}"
if have_icd && have_loader; then
  echo "setup: Vulkan loader and driver present, nothing to install"
  exit 0
fi

missing=()
have_loader || missing+=("the Vulkan loader (libvulkan1)")
have_icd || missing+=("a Vulkan driver (mesa-vulkan-drivers: lavapipe)")
echo "setup: missing ${missing[*]}; installing libvulkan1 and mesa-vulkan-drivers"

if ! command -v apt-get >/dev/null 2>&1; then
  echo "setup: no apt-get here. Install your distribution's Vulkan loader and Mesa Vulkan drivers" >&2
  echo "       (Fedora: vulkan-loader mesa-vulkan-drivers; Arch: vulkan-icd-loader vulkan-swrast)," >&2
  echo "       or a GPU vendor's driver, then run this again." >&2
  exit 1
fi
SUDO=""
if [ "$(id -u)" != "0" ]; then
  if ! command -v sudo >/dev/null 2>&1; then
    echo "setup: not root and no sudo: run as root: apt-get install -y mesa-vulkan-drivers libvulkan1" >&2
    exit 1
  fi
  SUDO="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq mesa-vulkan-drivers libvulkan1

if have_icd && have_loader; then
  echo "setup: installed; Vulkan loader and driver present"
else
  echo "setup: installed the packages but still find no Vulkan loader or driver" >&2
  exit 1
fi
