#!/usr/bin/env bash
# The main job: sets up .venv, runs a short seeded episode, prints per-robot
# localization error and writes a rendered PNG.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh "render,plots"
export SDL_VIDEODRIVER=dummy
.venv/bin/python -m baselines.demo "$@"
