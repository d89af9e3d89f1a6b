#!/usr/bin/env bash
# Set up semal-plugin in ./.venv: the system library Open3D needs, torch, then the package.
# Idempotent: a second run installs nothing new. TORCH_SPEC overrides the torch requirement.
#   --with-ray    the [ray] extra (compare --backend ray)
#   --with-label  the [label] extra and Debian's chromium (the labelling page's browser test)
#   --with-nerfstudio  the [nerfstudio] extra (the `nerfstudio` adapter and the `semal-data` dataparser)
#   --for-tests   everything the test suite exercises: the extras above and the test tools
set -euo pipefail
cd "$(dirname "$0")/.."
EXTRAS=test
for arg in "$@"; do
  case "$arg" in
    --with-ray) EXTRAS="$EXTRAS,ray" ;;
    --with-label) EXTRAS="$EXTRAS,label" ;;
    --with-nerfstudio) EXTRAS="$EXTRAS,nerfstudio" ;;
    --for-tests) EXTRAS="$EXTRAS,ray,label,nerfstudio" ;;
    *) echo "scripts/setup.sh: unknown option $arg (use --with-ray, --with-label, --with-nerfstudio, --for-tests)" >&2; exit 2 ;;
  esac
done

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1 || { apt-get update -q >/dev/null && apt-get install -y -q libusb-1.0-0 >/dev/null; }
  else
    echo "semal-plugin needs the system library libusb-1.0 for Open3D: install it (Debian/Ubuntu: sudo apt-get install libusb-1.0-0) and run scripts/setup.sh again." >&2
    exit 1
  fi
fi

# The browser that tests the labelling page: Debian's chromium (the test never downloads one).
if [[ ",$EXTRAS," == *",label,"* ]] && [ ! -x /usr/bin/chromium ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get install -y -q chromium >/dev/null 2>&1 || { apt-get update -q >/dev/null && apt-get install -y -q chromium >/dev/null; }
  else
    echo "the labelling page's browser test needs Debian's chromium: sudo apt-get install chromium" >&2
  fi
fi

# torch.compile of the `fast` training step (docs/performance.md#what-made-training-faster) needs a C++
# compiler on the CPU; without one, training runs eager (slower) and says so.
if ! command -v g++ >/dev/null && ! command -v c++ >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get install -y -q g++ >/dev/null 2>&1 || { apt-get update -q >/dev/null && apt-get install -y -q g++ >/dev/null; }
  else
    echo "no C++ compiler: the fast presets will train eager, ~1.3x slower (Debian/Ubuntu: sudo apt-get install g++)" >&2
  fi
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
# torch first and pinned: on this CPU machine kind 2.13.0 is a local CPU wheel; an unpinned torch
# would pull a multi-GB CUDA build from the registry. On a GPU machine the same pin gets CUDA.
# nerfstudio imports torchvision, and the registry's torchvision does not import beside the 2.13.0
# CPU wheel: the [nerfstudio] extra takes a torch/torchvision pair that does (on x86_64 a CUDA build
# that also runs on the CPU, ~5.5 GB; see docs/nerfstudio.md#install-cost).
TORCH_DEFAULT="torch==2.13.0"
TORCH_CHECK="import torch"
if [[ ",$EXTRAS," == *",nerfstudio,"* ]]; then
  case "$(uname -m)" in
    aarch64|arm64) TORCH_DEFAULT="torch==2.9.1 torchvision==0.24.1" ;;
    *) TORCH_DEFAULT="torch==2.14.1 torchvision==0.29.1" ;;
  esac
  TORCH_CHECK="import torch, torchvision.ops; torchvision.ops.nms"
fi
if ! .venv/bin/python -c "$TORCH_CHECK" >/dev/null 2>&1; then
  # shellcheck disable=SC2086  # TORCH_SPEC may name several requirements
  .venv/bin/python -m pip install -q ${TORCH_SPEC:-$TORCH_DEFAULT}
fi
.venv/bin/python -m pip install -q -e ".[$EXTRAS]"
# nerfstudio pins opencv-python-headless, which writes the same cv2/ as our
# opencv-contrib-python-headless: put contrib's back (SEEDS superpixels live in cv2.ximgproc).
if ! .venv/bin/python -c "import cv2; cv2.ximgproc.createSuperpixelSEEDS" >/dev/null 2>&1; then
  .venv/bin/python -m pip install -q --force-reinstall --no-deps \
    "opencv-contrib-python-headless==$(.venv/bin/python -c "import importlib.metadata as m; print(m.version('opencv-contrib-python-headless'))")"
fi
# What was installed, so that the tests of an installed extra fail instead of skipping.
echo "$EXTRAS" | tr ',' '\n' > .venv/semal-plugin-extras
