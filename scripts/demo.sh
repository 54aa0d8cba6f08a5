#!/usr/bin/env bash
# The main job on a fresh machine: set up .venv, then run `semslam demo` (simulated robot tour replayed over
# Zenoh into the daemon, map summary printed). Extra arguments go to `semslam demo` (see `--help`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/semslam -v demo "$@"
