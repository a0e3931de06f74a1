// sysid/assist/ukf/fused.wgsl — the assist env's UKF inside the runner's K-step loop (the hooks
// of src/engine/fused.rs): each env's thread carries its lane (sysid/assist/ukf/row.wgsl) in a private
// variable through the dispatch and runs `ukf_row` on every measurement row the env takes
// (noise included), with the arithmetic of the separate kernel (sysid/assist/ukf/kernel.wgsl), so the
// estimates are those of that kernel on the same rows. Composed with the runner after
// sysid/assist/model.wgsl, sysid/assist/ukf/row.wgsl and their constants; the env's `cfg` and human arm
// are the step kernel's own.
const FILTERING: bool = true;

// A lane and its step count (as an f32: exact below 2^24 rows).
const FUSED_FLOATS: u32 = LANE_FLOATS + 1u;

// [env][FUSED_FLOATS]: the filter state.
@group(0) @binding(13) var<storage, read_write> state: array<f32>;
// [env][10]: mean 5, std 5 (the separate kernel's layout; `write_estimate`).
@group(0) @binding(14) var<storage, read_write> est: array<f32>;

var<private> ukf_lane: Lane;

// Env i's lane as the last dispatch left it (engine/fused_flags.wgsl decides on the prior).
fn filter_load(i: u32) {
    let b = i * FUSED_FLOATS;
    ukf_lane = lane_load(b, u32(state[b + LANE_FLOATS]));
}

fn filter_prior() {
    ukf_lane = ukf_prior();
}

fn row3(first: u32) -> vec3<f32> {
    return vec3<f32>(measure_row[first], measure_row[first + 1u], measure_row[first + 2u]);
}

// Row layout: q, q̇, q̂, F, c (envs/assist/assist.wgsl's measure_put order).
fn filter_row() {
    ukf_lane = ukf_row(ukf_lane, row_of(row3(0u), row3(3u), row3(6u), measure_row[9], row3(10u)));
}

fn filter_end(i: u32) {
    let b = i * FUSED_FLOATS;
    lane_store(b, ukf_lane);
    state[b + LANE_FLOATS] = f32(ukf_lane.step);
    write_estimate(i, ukf_lane.m, ukf_lane.p);
}
