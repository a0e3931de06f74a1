#!/usr/bin/env bash
# The test suite, built with the features ./run.sh built (scripts/features.sh), so after
# ./run.sh it compiles only the test targets. Needs the software adapter (Mesa's
# lavapipe) that ./run.sh installs; extra arguments go to cargo test (e.g. `-- sweep`).
set -euo pipefail
cd "$(dirname "$0")"
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
    # Vulkan warns when XDG_RUNTIME_DIR is unset; give it a private directory.
    XDG_RUNTIME_DIR="$(mktemp -d)"
    chmod 700 "$XDG_RUNTIME_DIR"
    export XDG_RUNTIME_DIR
fi
exec cargo test --release --features "$(scripts/features.sh)" "$@"
