// sysid/octorotor/ukf_fused.wgsl — the octorotor's UKF inside the runner's K-step loop (the hooks of
// src/engine/fused.rs): each env's thread carries its eight rotors' filters (two UkfLanes) in
// private variables through the dispatch and runs `ukf_row` on every measurement row the
// env records, in the order and with the arithmetic of the separate kernel (sysid/octorotor/kernels.wgsl),
// so the estimates are those of that kernel on the same rows. Composed with the runner
// after sysid/octorotor/filter.wgsl and its constants.
const FILTERING: bool = true;

// [env][half]: the filter state.
@group(0) @binding(13) var<storage, read_write> filter_state: array<UkfLanes>;
// [env][half][3]: mean R/R0, its std, 0 (the layout of the separate kernels' estimates).
@group(0) @binding(14) var<storage, read_write> filter_est: array<vec4<f32>>;

var<private> ukf_lo: UkfLanes;
var<private> ukf_hi: UkfLanes;

// Env i's state as the last dispatch left it (engine/fused_flags.wgsl decides on the prior).
fn filter_load(i: u32) {
    ukf_lo = filter_state[2u * i];
    ukf_hi = filter_state[2u * i + 1u];
}

fn filter_prior() {
    ukf_lo = ukf_prior();
    ukf_hi = ukf_prior();
}

fn row4(first: u32) -> vec4<f32> {
    return vec4<f32>(measure_row[first], measure_row[first + 1u], measure_row[first + 2u], measure_row[first + 3u]);
}

// Row layout: ω1..8, v1..8, i1..8; rotors 1–4 are the low half.
fn filter_row() {
    ukf_lo = ukf_row(ukf_lo, row4(0u), row4(8u), row4(16u));
    ukf_hi = ukf_row(ukf_hi, row4(4u), row4(12u), row4(20u));
}

fn filter_end(i: u32) {
    filter_state[2u * i] = ukf_lo;
    filter_state[2u * i + 1u] = ukf_hi;
    let e = 6u * i;
    filter_est[e] = ukf_mean(ukf_lo);
    filter_est[e + 1u] = ukf_std(ukf_lo);
    filter_est[e + 2u] = vec4<f32>(0.0);
    filter_est[e + 3u] = ukf_mean(ukf_hi);
    filter_est[e + 4u] = ukf_std(ukf_hi);
    filter_est[e + 5u] = vec4<f32>(0.0);
}
