// engine/fused_flags.wgsl — the reset flags of a filter fused into the runner's K-step loop, the
// same for every such filter (src/engine/fused.rs): binding 15 (a u32 per env, 1 where the
// host asked for the prior), `filter_begin(i)` (the prior where env i's flag is set, else
// the filter's own `filter_load(i)`) and the entry point `filter_reset_main` (the prior for
// the flagged envs, without a step). The runner composes it after any fused filter's files.

// [env]: 1 where the host asked for the prior.
@group(0) @binding(15) var<storage, read_write> filter_flags: array<u32>;

// A flag the host set since the last dispatch starts the env's filter from its prior.
fn filter_begin(i: u32) {
    if (filter_flags[i] != 0u) {
        filter_flags[i] = 0u;
        filter_prior();
        return;
    }
    filter_load(i);
}

@compute @workgroup_size(64)
fn filter_reset_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= engine.num_envs) { return; }
    if (filter_flags[i] == 0u) { return; }
    filter_flags[i] = 0u;
    filter_prior();
    filter_end(i);
}
