// engine/filter_none.wgsl — no filter fused into the step kernel: the runner's filter hooks do
// nothing and are compiled out (src/engine/fused.rs describes the hooks).
const FILTERING: bool = false;

fn filter_begin(i: u32) {}

fn filter_prior() {}

fn filter_row() {}

fn filter_end(i: u32) {}
