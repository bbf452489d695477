#!/usr/bin/env bash
# Installs libtorch 2.13.0 (what tch 0.26 links against) from the PyPI `torch`
# wheel into a private venv, for `--features train` only. The default build and
# `empose demo` never need it. Prints the environment to export.
#
#   source <(scripts/install-libtorch.sh --env)   # install if needed, then export
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${EMPOSE_TORCH_VENV:-$root/.venv-torch}"
torch_dir="$venv/lib/python3.11/site-packages/torch"
if [ ! -f "$torch_dir/lib/libtorch_cpu.so" ]; then
  echo "installing libtorch (PyPI torch==2.13.0, ~530 MB download) into $venv" >&2
  python3.11 -m venv "$venv" >&2
  # --no-deps: the CPU build needs only these two CUDA stubs, not the 3.5 GB of
  # CUDA libraries torch declares (measured: 1.2 GB installed instead of 4.7 GB).
  "$venv/bin/pip" install --quiet --disable-pip-version-check --no-deps \
    torch==2.13.0 nvidia-cuda-runtime==13.0.96 nvidia-cuda-cupti==13.0.85 >&2
fi
if [ "${1:-}" = "--env" ]; then
  echo "export LIBTORCH=$torch_dir"
  echo "export LIBTORCH_BYPASS_VERSION_CHECK=0"
  echo "export LD_LIBRARY_PATH=$torch_dir/lib:$venv/lib/python3.11/site-packages/nvidia/cu13/lib:\${LD_LIBRARY_PATH:-}"
else
  echo "libtorch ready at $torch_dir; run: source <($0 --env)" >&2
fi
