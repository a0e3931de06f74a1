#!/usr/bin/env bash
# The Python package's tests. A virtual environment under target/pyenv (kept, so a rerun
# installs nothing new), the package built into it with `pip install ./python` (its cargo
# build uses the root target/ directory, so it reuses the engine's dependency builds and a
# rerun recompiles only what changed), then pytest over python/tests, the examples' quick
# runs included. Extra arguments go to pytest. ./test.sh runs this after the cargo tests.
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
    XDG_RUNTIME_DIR="$(mktemp -d)"
    chmod 700 "$XDG_RUNTIME_DIR"
    export XDG_RUNTIME_DIR
fi
venv="$root/target/pyenv"
python="${PYTHON:-python3}"
if [ ! -x "$venv/bin/python" ]; then
    mkdir -p "$root/target"
    if ! "$python" -m venv "$venv"; then
        # Debian's python3 keeps venv (ensurepip) in a package of its own.
        rm -rf "$venv"
        SUDO=""
        [ "$(id -u)" -eq 0 ] || SUDO="sudo"
        $SUDO apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq python3-venv >/dev/null
        "$python" -m venv "$venv"
    fi
fi
# What the tests and the examples need; installed again only when this list changes.
requirements="maturin>=1.9,<2 gymnasium>=1.1 numpy pytest matplotlib"
stamp="$venv/.paramix-requirements"
if [ "$(cat "$stamp" 2>/dev/null)" != "$requirements" ]; then
    # shellcheck disable=SC2086 # the list is split into its requirements on purpose
    "$venv/bin/pip" install --quiet --disable-pip-version-check $requirements
    echo "$requirements" >"$stamp"
fi
export PATH="$venv/bin:$PATH"
echo "== building the Python package (pip install ./python)"
CARGO_TARGET_DIR="$root/target" pip install --quiet --disable-pip-version-check \
    --no-build-isolation --no-deps ./python
# The CLI the tests compare with: what the cargo tests built, or the engine alone.
export PARAMIX_BIN="${PARAMIX_BIN:-$root/target/release/paramix}"
if [ ! -x "$PARAMIX_BIN" ]; then
    cargo build --release --quiet
fi
export PARAMIX_REQUIRE_BIN=1
echo "== the Python tests"
# From the root: in python/, `import paramix` would find the sources, not the installed package.
exec python -m pytest -q python/tests "$@"
