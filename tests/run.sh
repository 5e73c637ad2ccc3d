#!/usr/bin/env bash
# The test command: installs what the tests need into .venv/, runs the static checks
# (tests/lint.sh: ruff, ruff format, import-linter, mypy) and the whole suite.
# Extra arguments go to pytest (e.g. `bash tests/run.sh -k matrix`); SIS_SKIP_LINT=1 leaves
# the static checks out, and `-m "not slow and not browser"` is the fast loop.
set -euo pipefail
cd "$(dirname "$0")/.."

if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e '.[test]'

# The dashboard's browser tests drive Debian's Chromium through Playwright (no browser download).
if ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing Debian's chromium for the browser tests..."
    apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "chromium is missing: install it (sudo apt-get install chromium) for the browser tests" >&2
  fi
fi

if [ "${SIS_SKIP_LINT:-0}" != "1" ]; then
  bash tests/lint.sh
fi

# The slowest 25 tests are listed.
exec .venv/bin/python -m pytest --durations=25 "$@"
