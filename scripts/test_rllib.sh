#!/usr/bin/env bash
# The RLlib path's tests in .venv-rllib: PPO on two env runners of a local Ray, and the env's API tests on the
# gymnasium that ray pins (1.2.2 for ray 2.60), the second gymnasium path beside .venv's newest one.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_rllib.sh
export SDL_VIDEODRIVER=dummy MPLBACKEND=Agg
.venv-rllib/bin/python -c "import gymnasium, ray, torch; print('gymnasium', gymnasium.__version__, 'ray', ray.__version__, 'torch', torch.__version__)"
.venv-rllib/bin/python -m pytest tests/test_rllib.py tests/test_env_api.py tests/test_tasks.py -q -p no:warnings "$@"
