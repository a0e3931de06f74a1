// sysid/assist/rows.wgsl — the assist filters' separate kernels (sysid/assist/ukf/kernel.wgsl,
// sysid/assist/pf/kernel.wgsl) read a row from the measurement buffer the runner wrote,
// `[S, n, 13]`: q, q̇, the PD targets q̂, contact force F, the commands c. Needs the kernel's
// `measurements` and `args.n`; composed after sysid/assist/model.wgsl. (The UKF fused into the
// step kernel reads the runner's row instead: sysid/assist/ukf/fused.wgsl.)

const MEASURE_DIM: u32 = 13u;

fn meas3(t: u32, i: u32, first: u32) -> vec3<f32> {
    let b = (t * args.n + i) * MEASURE_DIM + first;
    return vec3<f32>(measurements[b], measurements[b + 1u], measurements[b + 2u]);
}

fn read_row(t: u32, i: u32) -> Row {
    let fc = meas3(t, i, 9u);
    let cmd = vec3<f32>(fc.y, fc.z, measurements[(t * args.n + i) * MEASURE_DIM + 12u]);
    return row_of(meas3(t, i, 0u), meas3(t, i, 3u), meas3(t, i, 6u), fc.x, cmd);
}
