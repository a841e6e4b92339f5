#!/usr/bin/env bash
# Set up ./.venv (first run only) and run the whole test suite.
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
exec "$VENV/bin/python" -m pytest -q "$@"
