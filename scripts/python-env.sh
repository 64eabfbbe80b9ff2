#!/usr/bin/env bash
# Makes .venv (git-ignored) with the Python side of the parity tests and
# benchmarks and of scripts/policy.py: gymnasium 1.4.0 and mujoco 3.17.0 from the wheels that
# scripts/setup.sh verified, numpy, safetensors, and tensorboard (its event
# reader, for the TensorBoard test), onnxruntime (the ONNX export test), eclipse-zenoh and cryptography
# (the Python actor, python/, installed too). Idempotent and quiet on success.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/setup.sh"
venv="$root/.venv"
stamp="$venv/.maxent-complete"
want="numpy==2.4.6 imageio==2.38.2 packaging==26.4 safetensors==0.7.0 tensorboard==2.20.0 protobuf==7.37.0 onnxruntime==1.32.0 mujoco==3.17.0 gymnasium==1.4.0 eclipse-zenoh==1.10.2 cryptography==46.0.3 maxent-actor"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
python3 -m venv "$venv"
"$venv/bin/pip" install --quiet --disable-pip-version-check \
  "$root"/.deps/wheels/mujoco-3.17.0-*.whl "$root"/.deps/wheels/gymnasium-1.4.0-py3-none-any.whl \
  numpy==2.4.6 imageio==2.38.2 packaging==26.4 safetensors==0.7.0 tensorboard==2.20.0 protobuf==7.37.0 onnxruntime==1.32.0 \
  eclipse-zenoh==1.10.2 cryptography==46.0.3
# The Python actor (python/, issue 28) as a user installs it; the tests run
# the working tree's copy (PYTHONPATH=python), so an edit needs no reinstall.
"$venv/bin/pip" install --quiet --disable-pip-version-check --no-deps "$root/python"
"$venv/bin/python" -c "import gymnasium, mujoco, numpy, zenoh, cryptography, maxent_actor; assert mujoco.__version__ == '3.17.0', mujoco.__version__; assert gymnasium.__version__ == '1.4.0'"
echo "$want" > "$stamp"
