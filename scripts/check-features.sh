#!/usr/bin/env bash
# Fails if two builds that should share their dependency builds would resolve a shared crate
# with different features. A difference gives that crate, and every crate above it, a second
# build (see the feature pins in Cargo.toml). Two checks:
# - `cargo build` against `cargo test`, for each feature set (none, learn, learn-wgpu): else
#   the test command after ./run.sh would rebuild most of wgpu and burn;
# - the engine alone (no features) against `learn` and `learn-wgpu`: ./run.sh builds the
#   engine first and the learner after it, which must then add only burn and paramix.
set -euo pipefail
cd "$(dirname "$0")/.."
status=0
tree() { cargo tree "$@" -f '{p} [{f}]' --prefix none | sed 's/ (\*)$//' | grep -v '^paramix ' | sort -u; }
# Crates of $2 whose features differ (or that are missing) in $3, reported under $1.
drift() {
    local d
    d="$(comm -23 <(echo "$2") <(echo "$3"))"
    if [ -n "$d" ]; then
        echo "$1:" >&2
        echo "$d" >&2
        status=1
    fi
}
engine="$(tree -e normal,build)"
for features in "" learn learn-wgpu; do
    args=(${features:+--features "$features"})
    build="$(tree "${args[@]}" -e normal,build)"
    test="$(tree "${args[@]}" -e normal,build,dev)"
    drift "features '${features:-none}': these resolve differently under cargo test" "$build" "$test"
    [ -n "$features" ] &&
        drift "these engine crates resolve differently with '$features'" "$engine" "$build"
done
[ "$status" -eq 0 ] && echo "check-features: the engine, the learner and the tests share every dependency build"
exit "$status"
