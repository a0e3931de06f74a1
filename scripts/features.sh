#!/usr/bin/env bash
# The cargo features ./run.sh and ./test.sh build with, so that both share one build of
# every dependency: `learn-wgpu` (PPO on burn's CPU devices and on its wgpu device) where
# the machine has a GPU, else `learn` (burn's CPU devices only; burn's wgpu backend, which
# nothing can use without a GPU, is not compiled). PARAMIX_FEATURES overrides the choice.
set -euo pipefail
if [ -n "${PARAMIX_FEATURES:-}" ]; then
    echo "$PARAMIX_FEATURES"
elif { command -v nvidia-smi >/dev/null && nvidia-smi -L >/dev/null 2>&1; } ||
    compgen -G "/dev/dri/renderD*" >/dev/null || [ -e /dev/kfd ]; then
    echo learn-wgpu
else
    echo learn
fi
