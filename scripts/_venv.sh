# Sourced by scripts/demo.sh and scripts/test.sh: create ./.venv once and install
# pico_gym (editable) with the versions pinned in constraints.txt.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PYTHON="${PYTHON:-python3}"
VENV="${VENV:-.venv}"
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
stamp="$VENV/.pico_gym_installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ constraints.txt -nt "$stamp" ]; then
  "$VENV/bin/python" -m pip install --quiet --upgrade pip
  "$VENV/bin/python" -m pip install --quiet -c constraints.txt -e ".[train,experiments,video,tensorboard,minari,docs,test]"
  touch "$stamp"
fi
export MUJOCO_GL="${MUJOCO_GL:-egl}"
