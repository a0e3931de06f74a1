#!/usr/bin/env bash
# Sets up a fresh Debian/Ubuntu machine (Mesa's software Vulkan adapter), builds paramix and
# runs the main job on the default adapter, in two parts. First the engine alone (no
# learner; its first results come after a few minutes of compiling): adapter report, a
# faulted flight, the integrator's accuracy table, the throughput benchmark and online
# identification. Then paramix again with the PPO learner (features from
# scripts/features.sh, the ones ./test.sh builds with: burn's wgpu backend only where there
# is a GPU; the engine's dependency builds are shared, so this compiles only burn, its
# dependencies and paramix) for the
# quick fault-tolerant-control and policy-blending studies (training, evaluation, figures,
# reports). Results land in runs/.
set -euo pipefail
cd "$(dirname "$0")"
if ! dpkg -s mesa-vulkan-drivers >/dev/null 2>&1; then
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mesa-vulkan-drivers >/dev/null
fi
command -v cargo >/dev/null || { echo "install Rust first: https://rustup.rs" >&2; exit 1; }
echo "== building the engine (the learner follows after the engine's results)"
cargo build --release --quiet
bin=./target/release/paramix
mkdir -p runs
$bin info
echo "== motor 3 at 1.7 Ω, nominal gains (trajectory: runs/fly_motor3_1.7ohm.csv)"
$bin fly --fault 3:7.17 --out runs/fly_motor3_1.7ohm.csv
$bin fly --fault 3:7.17 --json > runs/fly_motor3_1.7ohm.json
echo "== integrator accuracy vs the fine-step reference (runs/accuracy.jsonl)"
$bin accuracy --substeps 1,2,4 --json > runs/accuracy.jsonl
$bin accuracy --substeps 1,2,4 | tail -3
echo "== throughput, N = 256 Ki, K = 100 (runs/bench.jsonl)"
$bin bench --env octorotor --envs 262144 --steps 1000 --steps-per-dispatch 100 --json | tee runs/bench.jsonl
echo "== online identification: motor 3 going to 1-10 x R0 at t = 2 s, UKF / particle filter / noisy oracle (runs/identify/)"
$bin identify --envs 1024 --method ukf,pf,noisy --fault 3:1..10@2 --seconds 3 --out runs/identify
echo "== online identification of the human's impairments (assist, co-optimisation), UKF / noisy oracle (runs/identify_assist/)"
$bin identify --env assist --envs 1000 --method ukf,noisy --seconds 20 --out runs/identify_assist
features="$(scripts/features.sh)"
echo "== building the learner (features: $features; it reuses what the engine built and adds burn)"
cargo build --release --quiet --features "$features"
echo "== the fault-tolerant-control study, quick mode (runs/ftc/report.md, runs/ftc/figures/)"
$bin experiment ftc --quick --out runs/ftc
echo "== policy blending vs domain randomization on the assist env, quick mode (runs/blend/report.md, runs/blend/figures/)"
$bin experiment blend --quick --out runs/blend
