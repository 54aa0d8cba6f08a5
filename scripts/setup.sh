#!/usr/bin/env bash
# Create (or refresh) the project's virtual environment in .venv and install semslam with its test extras.
# Re-running is cheap: the install is skipped while pyproject.toml is unchanged.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  if ! "$PY" -m venv .venv; then
    echo "setup: '$PY -m venv' failed; on Debian install the venv module first: apt-get install python3-venv" >&2
    rm -rf .venv
    exit 1
  fi
  .venv/bin/python -m pip install -q --upgrade pip
fi
stamp=.venv/.semslam-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  .venv/bin/python -m pip install -q -e '.[test]'
  echo "$want" > "$stamp"
fi
