//! burn on the engine's own wgpu device (feature `learn-wgpu`): the engine's context handed
//! to burn as a `WgpuSetup`, and the wgpu buffer behind a tensor, so that the engine can copy
//! observations into, and actions out of, the policy's tensors on the device.
//!
//! Ordering: burn records its kernels and submits them on flush; the engine submits at
//! once. [`TensorBuffer::of`] flushes burn first, so the tensor's pending writes (and any
//! pending reads of memory it reuses) are on the queue before the engine's copy, and burn's
//! later kernels are submitted after it. One queue runs them in submission order.

use std::any::Any;
use std::sync::{Arc, Mutex};

use burn::backend::wgpu::AutoCompiler;
use burn::backend::Wgpu;
use burn::tensor::wgpu::WgpuSetup;
use burn::tensor::{Device, Tensor};
use cubecl_wgpu::WgpuServer;

use crate::engine::DeviceRows;
use crate::error::{Error, Result};
use crate::gpu::{DeviceFeatures, GpuContext};

/// The burn device (without autodiff) on `ctx`'s device and queue. burn registers a setup
/// once per process, so the device is made once per context and cloned after.
pub fn burn_device(ctx: &Arc<GpuContext>) -> Result<Device> {
    static REGISTERED: Mutex<Vec<(Arc<GpuContext>, Device)>> = Mutex::new(Vec::new());
    let mut reg = REGISTERED.lock().unwrap_or_else(|p| p.into_inner());
    if let Some((_, d)) = reg.iter().find(|(c, _)| Arc::ptr_eq(c, ctx)) {
        return Ok(d.clone());
    }
    if ctx.features != DeviceFeatures::Shared {
        return Err(Error::config(
            "device",
            "burn can only share a context opened with DeviceFeatures::Shared \
             (GpuContext::with_features, or ppo::train::context_for), which enables what \
             burn's kernels may use; or set share_device = false",
        ));
    }
    let setup = WgpuSetup {
        instance: ctx.instance.clone(),
        adapter: ctx.adapter.clone(),
        device: ctx.device.clone(),
        queue: ctx.queue.clone(),
        backend: ctx.adapter.get_info().backend,
    };
    let device = Device::wgpu_options()
        .setup(setup)
        .init()
        .map_err(|e| Error::Device {
            adapter: ctx.summary.to_string(),
            msg: format!("burn could not use the engine's device: {e}"),
        })?;
    reg.push((ctx.clone(), device.clone()));
    Ok(device)
}

/// The wgpu buffer region that holds a `[rows, cols]` f32 tensor on a shared device. The
/// tensor and burn's claim on its memory are held for as long as this lives, so the region
/// is neither freed nor handed to another tensor meanwhile.
pub struct TensorBuffer {
    buffer: wgpu::Buffer,
    offset: u64,
    _claim: Box<dyn Any + Send>,
    _tensor: Tensor<2>,
}

impl TensorBuffer {
    /// Finds the buffer behind `t` (contiguous, on burn's wgpu device) and flushes burn's
    /// pending work, so that what the engine submits next is ordered after it.
    pub fn of(t: &Tensor<2>) -> Result<Self> {
        let bad = |msg: String| Error::Gpu(format!("tensor buffer: {msg}"));
        let prim = t
            .clone()
            .try_into_primitive::<Wgpu>()
            .map_err(|e| bad(format!("not a tensor of burn's wgpu backend: {e:?}")))?;
        let dims = t.dims();
        let strides = prim.meta.strides();
        if strides.len() != 2 || strides[1] != 1 || strides[0] != dims[1] {
            return Err(bad(format!(
                "a {dims:?} tensor with strides {strides:?} is not contiguous"
            )));
        }
        let claim = prim
            .client
            .get_resource::<WgpuServer<AutoCompiler>>(prim.handle.clone())
            .map_err(|e| bad(format!("{e:?}")))?;
        let (buffer, offset) = {
            let r = claim.resource();
            (r.buffer.clone(), r.offset)
        };
        prim.client.flush().map_err(|e| bad(format!("{e:?}")))?;
        Ok(Self {
            buffer,
            offset,
            _claim: Box::new(claim),
            _tensor: t.clone(),
        })
    }

    pub fn rows(&self) -> DeviceRows<'_> {
        DeviceRows {
            buffer: &self.buffer,
            offset: self.offset,
        }
    }
}
