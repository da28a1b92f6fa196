#!/usr/bin/env bash
# Creates .venv-rllib (if missing) and installs the project with the dev and rllib extras.
# A separate venv: ray[rllib] pins gymnasium exactly (1.2.2 for ray 2.60), while .venv keeps the newest
# gymnasium the project accepts, so both gymnasium paths get tested.
# torch is pinned first: ray[rllib] needs torch but does not pin it, and a loose torch pulls a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=.venv-rllib
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --upgrade pip
fi
"$venv/bin/python" -m pip install --quiet "torch==2.13.0"
"$venv/bin/python" -m pip install --quiet -e ".[dev,rllib]"
