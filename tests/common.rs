//! Helpers shared by the integration tests.

use std::sync::{Arc, OnceLock};

use paramix::{AdapterChoice, GpuContext};

/// The software adapter, created once per test binary; `None` (with the reason printed)
/// where this machine has no adapter at all.
pub fn gpu() -> Option<Arc<GpuContext>> {
    static CTX: OnceLock<Option<Arc<GpuContext>>> = OnceLock::new();
    CTX.get_or_init(|| {
        match GpuContext::new(&AdapterChoice::Software)
            .or_else(|_| GpuContext::new(&AdapterChoice::Auto))
        {
            Ok(c) => Some(c),
            Err(e) => {
                eprintln!("SKIP: no wgpu adapter: {e}");
                None
            }
        }
    })
    .clone()
}

/// Skips the calling test (returns) when there is no adapter.
#[macro_export]
macro_rules! gpu_or_skip {
    () => {
        match $crate::common::gpu() {
            Some(c) => c,
            None => {
                eprintln!("SKIP {}: no wgpu adapter", module_path!());
                return;
            }
        }
    };
}
