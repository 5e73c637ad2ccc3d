#!/usr/bin/env bash
# The static checks of CI: ruff's lint rules and formatting on the whole tree, the import
# rules between the robot side, the contract and the service (import-linter contracts in
# pyproject.toml), and mypy on service/, robot_client/ and sis_contract/.
set -euo pipefail
cd "$(dirname "$0")/.."
echo "lint: ruff check" && .venv/bin/ruff check --quiet .
echo "lint: ruff format --check" && .venv/bin/ruff format --check --quiet .
echo "lint: import-linter" && .venv/bin/lint-imports --no-cache
echo "lint: mypy" && .venv/bin/mypy
