#!/usr/bin/env bash
# Install scslam on a fresh Debian/Ubuntu machine: the system library open3d needs (libusb-1.0-0),
# a virtual environment in .venv, PyTorch, and the project with its test dependencies and the viewer
# extra (rerun-sdk: scslam run --viz / --record, scslam view); OpenVINO, the CPU inference engine,
# is one of its dependencies; ncnn and pnnx (the Winograd engine) are installed with --no-deps.
#
#   TORCH_SPEC     the torch requirement to install first (default: torch==2.13.0).
#   TORCH_INDEX    an extra pip index for it, e.g. https://download.pytorch.org/whl/cpu for the CPU
#                  build on a normal PyPI machine, or https://download.pytorch.org/whl/cu124 for CUDA.
#   PYTHON         the interpreter to build the venv from (default: python3, 3.11 or newer).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

step() { printf '\n==> %s\n' "$*"; }

need_apt=()
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then need_apt+=(libusb-1.0-0); fi
if ! "$PYTHON" -c 'import ensurepip, venv' >/dev/null 2>&1; then need_apt+=(python3-venv); fi
if [ ${#need_apt[@]} -gt 0 ]; then
  step "installing system packages: ${need_apt[*]}"
  $SUDO apt-get update -q
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q "${need_apt[@]}"
fi

if [ ! -x .venv/bin/python ]; then
  step "creating the virtual environment .venv ($("$PYTHON" --version))"
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip

if .venv/bin/python -c 'import torch' >/dev/null 2>&1; then
  step "torch $(.venv/bin/python -c 'import torch; print(torch.__version__)') already installed"
else
  step "installing $TORCH_SPEC"
  if [ -n "${TORCH_INDEX:-}" ]; then
    .venv/bin/python -m pip install -q "$TORCH_SPEC" --extra-index-url "$TORCH_INDEX"
  else
    .venv/bin/python -m pip install -q "$TORCH_SPEC"
  fi
fi

step "installing scslam and its dependencies"
.venv/bin/python -m pip install -q -e ".[test,viz]"

# the Winograd engine (runtime.engine ncnn): --no-deps, because pnnx declares an unpinned torch
# that pip could satisfy with a CUDA build over the one installed above; its other needs are met
step "installing ncnn and pnnx (the Winograd inference engine and its converter)"
.venv/bin/python -m pip install -q --no-deps "ncnn==1.0.20261020" "pnnx==20261020" \
  || echo "warning: ncnn/pnnx not installed: runtime.engine ncnn falls back to OpenVINO"

step "checking the installation"
.venv/bin/python -c 'import torch, numpy, cv2, gtsam, open3d, evo, yaml, faiss; import rerun; print("torch", torch.__version__, "| open3d", open3d.__version__, "| numpy", numpy.__version__, "| rerun-sdk", rerun.__version__)'
.venv/bin/python -c 'import openvino; print("openvino", openvino.__version__, "(inference engine)")' \
  || echo "warning: openvino cannot be imported: the networks will run in torch (slower on a CPU)"
.venv/bin/python -c 'import ncnn, pnnx; print("ncnn", ncnn.__version__, "| pnnx", pnnx.__version__, "(Winograd engine)")' \
  || echo "warning: ncnn cannot be imported: runtime.engine ncnn falls back to OpenVINO"
echo "scslam installed: run it as .venv/bin/scslam (or activate with: source .venv/bin/activate)"
