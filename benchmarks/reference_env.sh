#!/usr/bin/env bash
# Builds the venv the public reference code needs, for `benchmarks/train_speed.py --reference`.
#
#   git clone https://github.com/idsia-robotics/leds-as-pretext ../leds-as-pretext
#   benchmarks/reference_env.sh ../reference-venv
#   python benchmarks/train_speed.py --reference ../leds-as-pretext --reference-python ../reference-venv/bin/python
#
# The reference imports torchvision, h5py, tensorboard and scikit-learn, and was written for numpy < 2.1. torch is
# pinned to cfkit's own pin (pyproject.toml), so both loops run the same kernels; pinning torchvision to its pair
# (0.(minor+15)) keeps pip from pulling a newer, CUDA, torch.
set -euo pipefail
venv=${1:?usage: benchmarks/reference_env.sh VENV_DIR}
torch_version=$(sed -n 's/^ *"torch==\([0-9.]*\)".*/\1/p' "$(dirname "$0")/../pyproject.toml")
minor=${torch_version#*.}; minor=${minor%%.*}
python3 -m venv "$venv"
"$venv/bin/pip" install -q "torch==$torch_version" "torchvision==0.$((minor + 15)).*" 'numpy<2.1' h5py \
  tensorboard scikit-learn pillow tqdm
# PyPI's torchvision is a CUDA build whose C operators cannot load beside a CPU torch; reference_loop.py lets its
# Python parts (all the reference uses: transforms) import. This line checks that.
"$venv/bin/python" -c "import sys; sys.path.insert(0, '$(dirname "$0")'); import reference_loop as r
print('reference venv:', r.importable_torchvision()); import torchvision, h5py, numpy, torch
print('torch', torch.__version__, 'torchvision', torchvision.__version__, 'numpy', numpy.__version__)"
