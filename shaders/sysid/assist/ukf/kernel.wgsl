// sysid/assist/ukf/kernel.wgsl — the assist UKF (sysid/assist/ukf/row.wgsl) as a kernel of its own, on the
// measurement buffer the runner wrote (`[S, n, 13]`, read by sysid/assist/rows.wgsl): one thread
// per env, its lane loaded, `args.rows` rows filtered, stored with its estimate. Composed
// after sysid/assist/ukf/row.wgsl and sysid/assist/rows.wgsl (src/sysid/assist/ukf/kernel.rs).

struct FilterArgs {
    n: u32,
    rows: u32,
    stride: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> args: FilterArgs;
@group(0) @binding(1) var<storage, read> measurements: array<f32>;
// [env][LANE_FLOATS]: mean 5, P 25 (rows), q_prev 3, l_min.
@group(0) @binding(2) var<storage, read_write> state: array<f32>;
// [env][10]: mean 5, std 5.
@group(0) @binding(3) var<storage, read_write> est: array<f32>;
@group(0) @binding(4) var<storage, read_write> reset_flags: array<u32>;
// Rows since the reset (the tremor's sign).
@group(0) @binding(5) var<storage, read_write> steps: array<u32>;

// ---------------------------------------------------------------------------------------
// Lanes in the state buffer, estimates, entry points.

fn load_lane(i: u32) -> Lane {
    return lane_load(i * LANE_FLOATS, steps[i]);
}

fn store_lane(i: u32, l: Lane) {
    lane_store(i * LANE_FLOATS, l);
    steps[i] = l.step;
}

@compute @workgroup_size(64)
fn ukf_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var i = gid.x; i < args.n; i += args.stride) {
        var l = load_lane(i);
        for (var t = 0u; t < args.rows; t++) {
            l = ukf_row(l, read_row(t, i));
        }
        store_lane(i, l);
        write_estimate(i, l.m, l.p);
    }
}

@compute @workgroup_size(64)
fn ukf_reset(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var i = gid.x; i < args.n; i += args.stride) {
        if (reset_flags[i] == 0u) {
            continue;
        }
        reset_flags[i] = 0u;
        let l = ukf_prior();
        store_lane(i, l);
        write_estimate(i, l.m, l.p);
    }
}
