#!/usr/bin/env bash
# Fails if `cargo build` and `cargo test` would resolve a shared dependency with different
# features, for each feature set we build (none, learn, learn-wgpu). A difference gives
# that crate, and every crate above it, a second build: the test command after ./run.sh
# would then rebuild most of wgpu and burn (see the feature pins in Cargo.toml).
set -euo pipefail
cd "$(dirname "$0")/.."
status=0
tree() { cargo tree "$@" -f '{p} [{f}]' --prefix none | sed 's/ (\*)$//' | sort -u; }
for features in "" learn learn-wgpu; do
    args=(${features:+--features "$features"})
    build="$(tree "${args[@]}" -e normal,build)"
    test="$(tree "${args[@]}" -e normal,build,dev)"
    # Crates of the build whose features differ in the test build.
    drift="$(comm -23 <(echo "$build") <(echo "$test"))"
    if [ -n "$drift" ]; then
        echo "features '${features:-none}': these resolve differently under cargo test:" >&2
        echo "$drift" >&2
        status=1
    fi
done
[ "$status" -eq 0 ] && echo "check-features: build and test share every dependency build"
exit "$status"
