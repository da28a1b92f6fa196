#!/usr/bin/env bash
# Builds the docs site (MkDocs + Material + mkdocstrings) into site/, warnings as errors, as CI does.
# `bash scripts/docs.sh serve` previews it at http://127.0.0.1:8000 instead.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! .venv/bin/python -c "import mkdocs, material, mkdocstrings_handlers.python" 2>/dev/null; then
  bash scripts/setup.sh docs
fi
export NO_MKDOCS_2_WARNING=1  # Material's banner about MkDocs 2 is not a docs problem
if [ "${1:-build}" = "serve" ]; then
  exec .venv/bin/python -m mkdocs serve
fi
.venv/bin/python -m mkdocs build --strict --site-dir site
echo "docs built: site/index.html"
