#!/usr/bin/env bash
# Set up .venv (if needed), lint, and run the whole test suite. Extra arguments go to pytest.
# Exits non-zero on any failure, and also when pytest collected no test at all (pytest exit code 5).
set -uo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh || exit 1
.venv/bin/ruff check . || exit 1
.venv/bin/python -m pytest "$@"
rc=$?
if [ "$rc" -eq 5 ]; then
  echo "scripts/test.sh: pytest collected no tests; failing on purpose" >&2
  exit 1
fi
exit "$rc"
