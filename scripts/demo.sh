#!/usr/bin/env bash
# Set up ./.venv (first run only) and run the main job (`pico-train demo`): collect
# 100 Husky demos, fit PICO, TACO and CTC on the same split, roll PICO and TACO out,
# print a side-by-side table and the path of the label-trace figure.
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
exec "$VENV/bin/pico-train" demo "$@"
