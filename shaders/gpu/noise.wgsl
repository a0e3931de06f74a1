// gpu/noise.wgsl — standard normals from the counter-based RNG, for exploration noise drawn on
// the device: out[r·dim + j] = rng_normal(RngKey(seed, r, counter), j), the same draws as
// `RngKey::normal` in src/engine/rng.rs. Appended to engine/common.wgsl.

struct NoiseArgs {
    rows: u32,
    dim: u32,
    seed_lo: u32,
    seed_hi: u32,
    counter: u32,
    stride: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> args: NoiseArgs;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(64)
fn noise_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    // Grid-stride loop: `stride` threads cover any number of rows.
    for (var r = gid.x; r < args.rows; r += args.stride) {
        let k = RngKey(args.seed_lo, args.seed_hi, r, args.counter);
        for (var j = 0u; j < args.dim; j++) {
            out[r * args.dim + j] = rng_normal(k, j);
        }
    }
}
