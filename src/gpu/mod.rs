//! wgpu plumbing: the device context, shader loading and device buffers.

pub mod buffers;
pub mod context;
pub mod shader;
pub mod twins;
pub mod wgsl;

pub mod noise;

pub use context::{AdapterChoice, AdapterSummary, DeviceFeatures, GpuContext};
