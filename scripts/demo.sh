#!/usr/bin/env bash
# Set up ./.venv (first run only) and run the main job: collect a small Husky
# dataset, pretrain the primitive library, fit PICO, evaluate, roll out, report.
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
exec "$VENV/bin/pico-train" demo "$@"
