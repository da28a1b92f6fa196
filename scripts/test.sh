#!/usr/bin/env bash
# The test command (what CI runs): sets up .venv, runs lint, type checks and the whole test suite
# (slow checks and the strict docs build included), then the RLlib path and the env API on ray's
# pinned gymnasium in .venv-rllib (scripts/test_rllib.sh). Arguments go to the main pytest run.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh "dev,train"
export SDL_VIDEODRIVER=dummy MPLBACKEND=Agg
.venv/bin/ruff check coopnav_env baselines training tests
.venv/bin/mypy
.venv/bin/python -m pytest "$@"
bash scripts/test_rllib.sh
