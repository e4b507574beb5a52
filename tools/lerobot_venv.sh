#!/bin/sh
# The virtual environment of tools/lerobot_check.py (run by hand, not by CI): LeRobot 0.7.1, the
# newest release that accepts torch 2.13.0, needs Python >= 3.12; lerobot-train needs the extras
# training (accelerate) and diffusion (diffusers, for --policy.type=diffusion).
#
#   sh tools/lerobot_venv.sh [VENV]        (default /work/lerobot-venv; PYTHON312=... picks the interpreter)
#
# PyPI has no CPU-only torch for Linux: its torch 2.13.0 wheel links the CUDA libraries and pulls
# them in (about 5.5 GB installed). Nothing here runs on a GPU.
set -eu
PY=${PYTHON312:-python3.12}
VENV=${1:-/work/lerobot-venv}
test -x "$VENV/bin/python" || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q torch==2.13.0 "lerobot[dataset,training,diffusion]==0.7.1"
"$VENV/bin/python" -c "import lerobot, torch; print('lerobot', lerobot.__version__, 'torch', torch.__version__)"
