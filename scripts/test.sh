#!/usr/bin/env bash
# Set up ./.venv (first run only) and run the whole test suite, one pytest worker per CPU core
# (pytest-xdist; a file's tests stay on one worker, so its module fixtures are built once).
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
exec "$VENV/bin/python" -m pytest -q -n auto --dist loadfile "$@"
