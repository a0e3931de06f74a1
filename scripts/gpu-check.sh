#!/usr/bin/env bash
# The GPU check: one script to run on a machine with a real GPU (docs/build.md, "The GPU
# check"). It builds with `learn-wgpu`, refuses a software adapter, runs the test suite with
# PARAMIX_REQUIRE_ADAPTER=1 (a GPU test that finds no adapter fails), measures the
# throughput of the octorotor and assist envs at 64 Ki / 1 Mi / 16 Mi envs, plain and with
# the UKF fused into the step kernel, beside the CPU reference at 64 Ki, and trains PPO on
# the pendulum with burn on the engine's own device. Writes one JSON per measurement and
# OUT/summary.json.
#
#   scripts/gpu-check.sh [--allow-software] [--sizes N,N,...] [--skip-tests] OUT
#   scripts/gpu-check.sh --build-only
#   scripts/gpu-check.sh --no-build [options] OUT
#
# --allow-software  accept a software adapter (to try the script on lavapipe); the default
#                   sizes are then 4 Ki / 16 Ki / 64 Ki, as 16 Mi envs on a CPU take minutes
# --sizes           the env counts, comma-separated
# --skip-tests      measurements only
# --build-only      build the binaries (paramix, the test binary) and stop; with them in
#                   place a machine without cargo or crates can run `--no-build`
# --no-build        use the binaries `--build-only` left: target/release/paramix and
#                   target/gpu-check/tests (under CARGO_TARGET_DIR where that is set)
set -euo pipefail
cd "$(dirname "$0")/.."
allow_software=0 build=1 build_only=0 tests=1 sizes="" out=""
while [ $# -gt 0 ]; do
    case "$1" in
        --allow-software) allow_software=1 ;;
        --no-build) build=0 ;;
        --build-only) build_only=1 ;;
        --skip-tests) tests=0 ;;
        --sizes) sizes="${2:?--sizes needs a list}"; shift ;;
        -*) echo "gpu-check: unknown option $1" >&2; exit 2 ;;
        *) [ -z "$out" ] || { echo "gpu-check: one OUT directory, got $out and $1" >&2; exit 2; }
           out="$1" ;;
    esac
    shift
done
if [ "$build_only" -eq 0 ] && [ -z "$out" ]; then
    echo "usage: scripts/gpu-check.sh [--allow-software] [--sizes N,...] [--skip-tests] [--no-build] OUT" >&2
    exit 2
fi
if [ -n "$sizes" ] && ! [[ "$sizes" =~ ^[1-9][0-9]*(,[1-9][0-9]*)*$ ]]; then
    echo "gpu-check: --sizes wants positive env counts separated by commas, got '$sizes'" >&2
    exit 2
fi
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
    XDG_RUNTIME_DIR="$(mktemp -d)"
    chmod 700 "$XDG_RUNTIME_DIR"
    export XDG_RUNTIME_DIR
fi
target="${CARGO_TARGET_DIR:-target}"
bin="$target/release/paramix"
test_bin="$target/gpu-check/tests"
if [ "$build" -eq 1 ]; then
    echo "== building with learn-wgpu"
    cargo build --release --quiet --features learn-wgpu
    exe="$(cargo test --release --quiet --features learn-wgpu --no-run --message-format=json |
        sed -n 's/.*"executable":"\([^"]*\)".*/\1/p' | grep '/main-' | head -n 1)"
    [ -n "$exe" ] || { echo "gpu-check: cargo built no test binary" >&2; exit 1; }
    mkdir -p "$target/gpu-check"
    cp "$exe" "$test_bin"
fi
[ "$build_only" -eq 0 ] || { echo "gpu-check: built $bin and $test_bin"; exit 0; }
for f in "$bin" "$test_bin"; do
    [ -x "$f" ] || { echo "gpu-check: $f is missing: run with --build-only first, or without --no-build" >&2; exit 2; }
done
mkdir -p "$out"
started="$(date -u +%Y-%m-%dT%H:%M:%SZ)"
t0=$SECONDS

# The adapter: a software one is refused unless asked for.
"$bin" info --json > "$out/adapter.json"
if grep -q '"chosen":{"error"' "$out/adapter.json"; then
    echo "gpu-check: no adapter: $(cat "$out/adapter.json")" >&2
    exit 1
fi
device_type="$(sed -n 's/.*"chosen":{"adapter":{[^}]*"device_type":"\([^"]*\)".*/\1/p' "$out/adapter.json")"
adapter="$(sed -n 's/.*"chosen":{"adapter":{[^}]*"name":"\([^"]*\)".*/\1/p' "$out/adapter.json")"
echo "== adapter: $adapter ($device_type)"
if [ "$device_type" = Cpu ] && [ "$allow_software" -eq 0 ]; then
    echo "gpu-check: the chosen adapter '$adapter' is a software (CPU) adapter; this check measures a GPU (pass --allow-software to run it anyway)" >&2
    exit 2
fi
[ -n "$sizes" ] || if [ "$device_type" = Cpu ]; then sizes=4096,16384,65536; else sizes=65536,1048576,16777216; fi
software=$([ "$device_type" = Cpu ] && echo true || echo false)

# The test suite, every GPU test required to find its adapter.
tests_json='null'
if [ "$tests" -eq 1 ]; then
    echo "== tests (PARAMIX_REQUIRE_ADAPTER=1)"
    set +e
    # The tests' adapter is the one chosen above (they prefer the software one otherwise).
    PARAMIX_ADAPTER="${PARAMIX_ADAPTER:-auto}" PARAMIX_REQUIRE_ADAPTER=1 PARAMIX_BIN="$bin" \
        "$test_bin" > "$out/tests.log" 2>&1
    rc=$?
    set -e
    result="$(grep '^test result:' "$out/tests.log" | tail -n 1)"
    num() { # the count before $1 in the result line, or null where there is none
        local n
        n="$(sed -n "s/.* \([0-9][0-9]*\) $1.*/\1/p" <<< "$result")"
        echo "${n:-null}"
    }
    tests_json="{\"exit_code\":$rc,\"passed\":$(num passed),\"failed\":$(num failed),\"log\":\"tests.log\"}"
    echo "$tests_json" > "$out/tests.json"
    echo "   $result (exit $rc)"
fi

# Throughput: each env, plain and with the fused UKF, at each size; the CPU reference at the
# first size. A size the device cannot hold is recorded with the engine's refusal.
measurements=()
bench() { # NAME ARGS...
    local name="$1"
    shift
    local file="$out/bench_$name.json"
    if "$bin" bench --json "$@" > "$file" 2> "$out/bench_$name.err"; then
        rm -f "$out/bench_$name.err"
        printf '   %-40s %8.1f M env-steps/s\n' "$name" \
            "$(sed -n 's/.*"env_steps_per_s":\([0-9.e+-]*\).*/\1/p' "$file" | awk '{print $1/1e6}')"
    else
        local msg
        msg="$(tail -n 1 "$out/bench_$name.err" | sed 's/\\/\\\\/g; s/"/\\"/g')"
        echo "{\"name\":\"$name\",\"error\":\"$msg\"}" > "$file"
        echo "   $name: $msg"
    fi
    measurements+=("bench_$name.json")
}
echo "== throughput (K = 100)"
IFS=, read -r -a size_list <<< "$sizes"
for env in octorotor assist; do
    for filter in none ukf-fused; do
        for n in "${size_list[@]}"; do
            # About 10^9 env steps per measurement on a GPU (a few seconds), at least one dispatch.
            steps=$(( n >= 1048576 ? 100 : 1000 ))
            [ "$software" = false ] || steps=100
            bench "${env}_${filter}_wgpu_$n" --env "$env" --envs "$n" --steps "$steps" \
                --steps-per-dispatch 100 --backend wgpu --filter "$filter"
        done
        bench "${env}_${filter}_cpu_${size_list[0]}" --env "$env" --envs "${size_list[0]}" \
            --steps 100 --steps-per-dispatch 100 --backend cpu --filter "$filter"
    done
done

# PPO on the pendulum with burn on the engine's device (observations never leave it).
echo "== PPO, pendulum, burn on the engine's wgpu device"
cat > "$out/ppo_pendulum.toml" <<'TOML'
device = "wgpu"
runner = "wgpu"
share_device = true
TOML
ppo_start=$SECONDS
if "$bin" train --env pendulum --config "$out/ppo_pendulum.toml" --out "$out/ppo_pendulum" --json \
    > "$out/ppo_pendulum.json" 2> "$out/ppo_pendulum.err"; then
    rm -f "$out/ppo_pendulum.err"
    echo "   $(cat "$out/ppo_pendulum.json") ($((SECONDS - ppo_start)) s)"
else
    msg="$(tail -n 1 "$out/ppo_pendulum.err" | sed 's/\\/\\\\/g; s/"/\\"/g')"
    echo "{\"error\":\"$msg\"}" > "$out/ppo_pendulum.json"
    echo "   PPO failed: $msg"
fi
measurements+=("ppo_pendulum.json")

# The summary: the adapter, the tests, and every measurement file's content.
{
    printf '{"started":"%s","seconds":%d,"software_adapter":%s,"sizes":[%s],' \
        "$started" "$((SECONDS - t0))" "$software" "$sizes"
    printf '"adapter":%s,"tests":%s,"measurements":{' "$(cat "$out/adapter.json")" "$tests_json"
    sep=""
    for m in "${measurements[@]}"; do
        printf '%s"%s":%s' "$sep" "${m%.json}" "$(tr -d '\n' < "$out/$m")"
        sep=","
    done
    printf '}}\n'
} > "$out/summary.json.tmp"
mv "$out/summary.json.tmp" "$out/summary.json"
echo "gpu-check: $out/summary.json ($((SECONDS - t0)) s)"
