#!/usr/bin/env bash
# Compares two builds (or two shader directories) of `paramix bench` on a noisy 2-core VM:
# each round runs A and B at the same time, one pinned llvmpipe thread per core, and swaps
# the cores every round, so that the host's slow spells hit both; it prints B/A per round
# and the median. (Run one after the other, the two read ±15 % apart within minutes on the
# development VMs; at once, most rounds agree to ±2 %.)
#
#   scripts/ab-at-once.sh ROUNDS A B [paramix bench arguments...]
#
# A and B are a paramix binary, optionally with a shader directory for PARAMIX_SHADER_DIR
# after a colon (BINARY:SHADERS, which must match the binary's layout). The bench arguments
# default to `--env assist --backend wgpu --envs 16384 --steps 2000`.
# Example: scripts/ab-at-once.sh 8 ../old/target/release/paramix target/release/paramix
set -euo pipefail
if [ $# -lt 3 ]; then
    sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
rounds=$1 a=$2 b=$3
shift 3
args=("$@")
[ ${#args[@]} -gt 0 ] || args=(--env assist --backend wgpu --envs 16384 --steps 2000)
[ "$(nproc)" -ge 2 ] || { echo "ab-at-once: needs two cores" >&2; exit 2; }
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
    XDG_RUNTIME_DIR="$(mktemp -d)"
    chmod 700 "$XDG_RUNTIME_DIR"
    export XDG_RUNTIME_DIR
fi
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# one CORE VARIANT OUT: env-steps/s of one pinned run into OUT.
one() {
    local bin=${2%%:*} shaders=
    [ "$2" = "${2#*:}" ] || shaders=${2#*:}
    [ -x "$bin" ] || { echo "ab-at-once: $bin is not an executable" >&2; return 1; }
    (
        if [ -n "$shaders" ]; then export PARAMIX_SHADER_DIR=$shaders; else unset PARAMIX_SHADER_DIR; fi
        taskset -c "$1" env LP_NUM_THREADS=1 "$bin" bench "${args[@]}" --json 2>"$3.err"
    ) | python3 -c 'import json, sys; print(json.loads(sys.stdin.readline())["env_steps_per_s"])' >"$3"
}
for r in $(seq 1 "$rounds"); do
    if [ $((r % 2)) = 1 ]; then ca=0 cb=1; else ca=1 cb=0; fi
    one $ca "$a" "$work/a" &
    pa=$!
    one $cb "$b" "$work/b" &
    pb=$!
    if ! wait $pa || ! wait $pb; then
        cat "$work"/*.err >&2
        exit 1
    fi
    echo "$(cat "$work/a") $(cat "$work/b")" >>"$work/all"
    python3 -c "import sys; x, y = map(float, sys.argv[1:]); print(f'round {$r}: A {x/1e6:.2f}  B {y/1e6:.2f} M env-steps/s  B/A {y/x:.3f}')" $(cat "$work/a") $(cat "$work/b")
done
python3 - "$work/all" <<'PY'
import statistics, sys
rows = [tuple(map(float, l.split())) for l in open(sys.argv[1])]
ratios = sorted(b / a for a, b in rows)
print(f"B/A median {statistics.median(ratios):.3f} over {len(ratios)} rounds (range {ratios[0]:.3f}–{ratios[-1]:.3f})")
PY
