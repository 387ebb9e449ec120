#!/usr/bin/env bash
# Makes sure this machine can build and run dino-sd's `mpi` feature: an MPI launcher (mpirun), the
# MPI library and its headers (rsmpi links it and reads mpi.h), and libclang (rsmpi's bindgen).
# On Debian or Ubuntu it installs Open MPI (openmpi-bin libopenmpi-dev) and libclang-dev with
# apt-get, as root or through sudo, where they are missing. Idempotent. Used by .ci/run.
set -euo pipefail

have_mpi() {
  command -v mpirun >/dev/null 2>&1 && command -v mpicc >/dev/null 2>&1
}
have_clang() {
  ls /usr/lib/llvm-*/lib/libclang*.so* /usr/lib/*/libclang*.so* >/dev/null 2>&1
}
if have_mpi && have_clang; then
  echo "setup-mpi: $(mpirun --version | head -1) and libclang present, nothing to install"
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "setup-mpi: no apt-get here. Install an MPI library with its headers and mpicc (Open MPI or" >&2
  echo "           MPICH; Fedora: openmpi-devel, Arch: openmpi) and libclang, then run this again." >&2
  exit 1
fi
SUDO=""
if [ "$(id -u)" != "0" ]; then
  if ! command -v sudo >/dev/null 2>&1; then
    echo "setup-mpi: not root and no sudo: run as root: apt-get install -y openmpi-bin libopenmpi-dev libclang-dev" >&2
    exit 1
  fi
  SUDO="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq || true
$SUDO apt-get install -y -qq openmpi-bin libopenmpi-dev libclang-dev >/dev/null
have_mpi && have_clang || { echo "setup-mpi: the install did not bring mpirun, mpicc and libclang" >&2; exit 1; }
echo "setup-mpi: installed $(mpirun --version | head -1) and libclang"
