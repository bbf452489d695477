#!/usr/bin/env bash
# Installs libtorch 2.13.0 (what tch 0.26 links against) from the PyPI `torch`
# wheel into a private venv, for `--features train` only. The default build and
# `empose demo` never need it. Prints the environment to export.
#
#   source <(scripts/install-libtorch.sh --env)   # install if needed, then export
#   scripts/install-libtorch.sh --cuda --env      # the same with CUDA (train --device cuda)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${EMPOSE_TORCH_VENV:-$root/.venv-torch}"
torch_dir="$venv/lib/python3.11/site-packages/torch"
cuda=0
env_out=0
for arg in "$@"; do
  case "$arg" in
    --cuda) cuda=1 ;;
    --env) env_out=1 ;;
    *) echo "usage: $0 [--cuda] [--env]" >&2; exit 2 ;;
  esac
done
if [ ! -f "$torch_dir/lib/libtorch_cpu.so" ]; then
  echo "installing libtorch (PyPI torch==2.13.0, ~530 MB download) into $venv" >&2
  python3.11 -m venv "$venv" >&2
  # --no-deps: the CPU build needs only these two CUDA stubs, not the 3.5 GB of
  # CUDA libraries torch declares (measured: 1.2 GB installed instead of 4.7 GB).
  "$venv/bin/pip" install --quiet --disable-pip-version-check --no-deps \
    torch==2.13.0 nvidia-cuda-runtime==13.0.96 nvidia-cuda-cupti==13.0.85 >&2
fi
# --cuda (for `empose train --device cuda`): the CUDA libraries that
# libtorch_cuda.so loads, found through its RPATH inside the venv.
if [ "$cuda" = 1 ] && [ ! -f "$venv/lib/python3.11/site-packages/nvidia/cudnn/lib/libcudnn.so.9" ]; then
  echo "installing torch==2.13.0's CUDA libraries (~3.5 GB) into $venv" >&2
  "$venv/bin/pip" install --quiet --disable-pip-version-check torch==2.13.0 >&2
fi
if [ "$env_out" = 1 ]; then
  echo "export LIBTORCH=$torch_dir"
  echo "export LIBTORCH_BYPASS_VERSION_CHECK=0"
  echo "export LD_LIBRARY_PATH=$torch_dir/lib:$venv/lib/python3.11/site-packages/nvidia/cu13/lib:\${LD_LIBRARY_PATH:-}"
else
  echo "libtorch ready at $torch_dir; run: source <($0 --env)" >&2
fi
