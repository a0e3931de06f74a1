//! Device buffers: chunk planning under the adapter's binding limit, buffer creation inside
//! an out-of-memory error scope, and mapped readback of many ranges in one wait.

use crate::error::{Error, Result};
use crate::gpu::GpuContext;

/// Envs per workgroup of every kernel (`@workgroup_size(64)`).
pub const WORKGROUP: usize = 64;

/// Splits `n` envs into contiguous chunks so that no per-env array of a chunk exceeds
/// `max_binding` bytes and no dispatch exceeds `max_groups` workgroups.
pub fn plan_chunks(
    n: usize,
    max_elem_bytes: usize,
    max_binding: u64,
    max_groups: u32,
    cap: Option<usize>,
) -> Vec<(usize, usize)> {
    let by_binding = (max_binding / max_elem_bytes.max(1) as u64) as usize;
    let by_groups = max_groups as usize * WORKGROUP;
    let mut per = by_binding.min(by_groups).min(cap.unwrap_or(usize::MAX));
    if per >= WORKGROUP {
        per -= per % WORKGROUP;
    }
    let per = per.max(1);
    (0..n)
        .step_by(per)
        .map(|start| (start, per.min(n - start)))
        .collect()
}

/// A storage buffer of `bytes` (at least 16) that can be copied from and written to.
pub fn storage(device: &wgpu::Device, label: &str, bytes: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(16).next_multiple_of(4),
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

pub fn uniform(device: &wgpu::Device, label: &str, bytes: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.next_multiple_of(16),
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

pub fn staging(device: &wgpu::Device, label: &str, bytes: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(16).next_multiple_of(4),
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// Runs `make` inside an out-of-memory scope; an allocation failure becomes a typed error.
pub fn allocate<T>(ctx: &GpuContext, n: usize, need: u64, make: impl FnOnce() -> T) -> Result<T> {
    let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let out = make();
    match pollster::block_on(scope.pop()) {
        None => Ok(out),
        Some(_) => Err(Error::OutOfMemory {
            n: n as u64,
            need_mib: need >> 20,
            budget_mib: ctx.memory_budget >> 20,
            adapter: ctx.summary.to_string(),
        }),
    }
}

/// Maps the first `len` bytes of every staging buffer, waits once, and copies them out.
pub fn read_staging(ctx: &GpuContext, bufs: &[(&wgpu::Buffer, u64)]) -> Result<Vec<Vec<u8>>> {
    let (tx, rx) = std::sync::mpsc::channel();
    for (k, (buf, len)) in bufs.iter().enumerate() {
        let tx = tx.clone();
        buf.slice(..*len).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send((k, r));
        });
    }
    drop(tx);
    ctx.wait()?;
    for (_, r) in rx.iter() {
        r.map_err(|e| Error::Gpu(format!("readback failed: {e}")))?;
    }
    bufs.iter()
        .map(|(buf, len)| {
            let bytes = buf
                .slice(..*len)
                .get_mapped_range()
                .map(|view| view.to_vec())
                .map_err(|e| Error::Gpu(format!("readback mapping failed: {e}")));
            buf.unmap();
            bytes
        })
        .collect()
}

/// `bytes` of `buf` from byte `offset`, copied to a fresh staging buffer and read back.
pub fn read_back(ctx: &GpuContext, buf: &wgpu::Buffer, offset: u64, bytes: u64) -> Result<Vec<u8>> {
    let staging = staging(&ctx.device, "read back", bytes);
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    enc.copy_buffer_to_buffer(buf, offset, &staging, 0, bytes);
    ctx.queue.submit([enc.finish()]);
    Ok(read_staging(ctx, &[(&staging, bytes)])?.remove(0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_cover_every_env_once_and_respect_limits() {
        let chunks = plan_chunks(1 << 20, 100, 128 << 20, 65_535, None);
        assert_eq!(chunks.len(), 1);
        let chunks = plan_chunks(3_000_000, 100, 128 << 20, 65_535, None);
        assert!(chunks.len() >= 3);
        let mut next = 0;
        for (start, len) in &chunks {
            assert_eq!(*start, next);
            assert!(*len as u64 * 100 <= 128 << 20);
            assert!(*len <= 65_535 * WORKGROUP);
            next = start + len;
        }
        assert_eq!(next, 3_000_000);
        let chunks = plan_chunks(1000, 100, 128 << 20, 65_535, Some(300));
        assert_eq!(chunks, vec![(0, 256), (256, 256), (512, 256), (768, 232)]);
    }
}
