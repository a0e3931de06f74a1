#!/usr/bin/env bash
# The test suite, built with the features ./run.sh built (scripts/features.sh), so after
# ./run.sh it compiles only the test targets. Needs the software adapter (Mesa's
# lavapipe) that ./run.sh installs; extra arguments go to cargo test (e.g. `-- sweep`).
# Then the Python package's tests (python/test.sh: a venv under target/pyenv, the package
# built into it, pytest); PARAMIX_PYTHON_TESTS=0 skips them.
set -euo pipefail
cd "$(dirname "$0")"
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
    # Vulkan warns when XDG_RUNTIME_DIR is unset; give it a private directory.
    XDG_RUNTIME_DIR="$(mktemp -d)"
    chmod 700 "$XDG_RUNTIME_DIR"
    export XDG_RUNTIME_DIR
fi
cargo test --release --features "$(scripts/features.sh)" "$@"
if [ "${PARAMIX_PYTHON_TESTS:-1}" != 0 ]; then
    python/test.sh
fi
