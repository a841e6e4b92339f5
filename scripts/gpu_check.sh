#!/usr/bin/env bash
# On a machine with a CUDA GPU: fit every method on the CPU and on the GPU from the same seed, compare
# their losses and metrics, and time both (benchmarks/gpu_check.py; exit 2 when torch sees no GPU).
# The CPU-only torch pinned in constraints.txt sees none: install a CUDA build of the same version first.
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
exec "$VENV/bin/python" benchmarks/gpu_check.py "$@"
