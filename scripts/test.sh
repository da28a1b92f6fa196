#!/usr/bin/env bash
# The test command: sets up .venv, then runs lint, type checks and the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh "dev,train"
export SDL_VIDEODRIVER=dummy MPLBACKEND=Agg
.venv/bin/ruff check coopnav_env baselines training tests
.venv/bin/mypy
.venv/bin/python -m pytest "$@"
