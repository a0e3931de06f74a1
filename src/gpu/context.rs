//! The GPU context: adapter selection (discrete > integrated > software), the device and
//! queue, and the facts about the chosen adapter that every result records.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use serde::Serialize;

use crate::error::{Error, Result};

/// Environment variable that forces an adapter choice (same syntax as `--adapter`).
pub const ADAPTER_ENV: &str = "PARAMIX_ADAPTER";
/// Environment variable that overrides the device-memory budget, in MiB.
pub const MEMORY_ENV: &str = "PARAMIX_DEVICE_MEMORY_MIB";

/// Which adapter to use.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub enum AdapterChoice {
    /// A discrete GPU if present, else any GPU, else the software adapter.
    #[default]
    Auto,
    /// Any hardware GPU (discrete preferred); an error if there is none.
    Gpu,
    /// The CPU software adapter (Mesa lavapipe or llvmpipe).
    Software,
    /// The first adapter whose name contains this text (case-insensitive).
    Name(String),
}

impl FromStr for AdapterChoice {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Ok(match s.trim().to_ascii_lowercase().as_str() {
            "" => return Err(Error::config("adapter", "empty adapter name")),
            "auto" => AdapterChoice::Auto,
            "gpu" => AdapterChoice::Gpu,
            "software" | "cpu" => AdapterChoice::Software,
            _ => AdapterChoice::Name(s.trim().to_string()),
        })
    }
}

impl fmt::Display for AdapterChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AdapterChoice::Auto => write!(f, "auto"),
            AdapterChoice::Gpu => write!(f, "gpu"),
            AdapterChoice::Software => write!(f, "software"),
            AdapterChoice::Name(n) => write!(f, "name:{n}"),
        }
    }
}

impl AdapterChoice {
    /// The choice from `PARAMIX_ADAPTER`, or `Auto` when it is unset.
    pub fn from_env() -> Result<Self> {
        match std::env::var(ADAPTER_ENV) {
            Ok(v) if !v.trim().is_empty() => v.parse(),
            _ => Ok(AdapterChoice::Auto),
        }
    }
}

/// What every result records about the adapter it ran on.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
}

impl AdapterSummary {
    fn of(info: &wgpu::AdapterInfo) -> Self {
        Self {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: format!("{} {}", info.driver, info.driver_info)
                .trim()
                .to_string(),
        }
    }

    pub fn is_software(&self) -> bool {
        self.device_type == "Cpu"
    }
}

impl fmt::Display for AdapterSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({}, {})", self.name, self.backend, self.device_type)
    }
}

/// Which features the engine asks the device for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum DeviceFeatures {
    /// None: the engine's kernels need only core WGSL.
    #[default]
    Engine,
    /// Every feature the adapter offers (but mappable primary buffers), the way burn's wgpu
    /// runtime opens its own device, so the device can be handed to burn and serve both the
    /// envs and the policy (see `ppo::shared`).
    Shared,
}

/// Instance, adapter, device and queue, created once and shared by every runner.
pub struct GpuContext {
    /// Kept so that the handles can be given to another wgpu user (burn's `WgpuSetup`).
    pub instance: wgpu::Instance,
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub summary: AdapterSummary,
    /// Bytes of device memory the engine may allocate in all.
    pub memory_budget: u64,
    pub features: DeviceFeatures,
}

fn rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

fn is_hardware(t: wgpu::DeviceType) -> bool {
    !matches!(t, wgpu::DeviceType::Cpu)
}

/// Every adapter wgpu can see, each with the instance that found it: Vulkan/Metal/DX12
/// first, then GL.
pub fn enumerate_adapters() -> Vec<(wgpu::Instance, wgpu::Adapter)> {
    let mut all = Vec::new();
    for backends in [wgpu::Backends::PRIMARY, wgpu::Backends::GL] {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = backends;
        let instance = wgpu::Instance::new(desc);
        for a in pollster::block_on(instance.enumerate_adapters(backends)) {
            all.push((instance.clone(), a));
        }
    }
    all
}

/// Picks an adapter by `choice` among `adapters` (in the order given, best rank first).
fn pick(
    adapters: Vec<(wgpu::Instance, wgpu::Adapter)>,
    choice: &AdapterChoice,
) -> Result<(wgpu::Instance, wgpu::Adapter)> {
    let names: Vec<String> = adapters
        .iter()
        .map(|(_, a)| AdapterSummary::of(&a.get_info()).to_string())
        .collect();
    let mut ranked: Vec<(u8, usize, (wgpu::Instance, wgpu::Adapter))> = adapters
        .into_iter()
        .enumerate()
        .map(|(i, a)| (rank(a.1.get_info().device_type), i, a))
        .collect();
    ranked.sort_by_key(|(r, i, _)| (*r, *i));
    let found = if names.is_empty() {
        String::new()
    } else {
        format!(" (found: {})", names.join("; "))
    };
    let wanted = choice.to_string();
    let advice = if names.is_empty() {
        "For the CPU software adapter install Mesa's Vulkan driver (Debian/Ubuntu: \
         `apt-get install mesa-vulkan-drivers`), or use the CPU reference backend \
         (`--backend cpu`)"
            .to_string()
    } else {
        "Choose one of those with --adapter (auto, gpu, software, or a part of its name), \
         or use the CPU reference backend (`--backend cpu`)"
            .to_string()
    };
    ranked
        .into_iter()
        .map(|(_, _, a)| a)
        .find(|(_, a)| {
            let info = a.get_info();
            match choice {
                AdapterChoice::Auto => true,
                AdapterChoice::Gpu => is_hardware(info.device_type),
                AdapterChoice::Software => !is_hardware(info.device_type),
                AdapterChoice::Name(n) => info.name.to_lowercase().contains(&n.to_lowercase()),
            }
        })
        .ok_or(Error::NoAdapter {
            wanted,
            found,
            advice,
        })
}

/// Host memory the kernel reports as available, in bytes (Linux; None elsewhere).
fn mem_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// The budget `PARAMIX_DEVICE_MEMORY_MIB` sets, if it is set.
fn budget_override() -> Result<Option<u64>> {
    match std::env::var(MEMORY_ENV) {
        Ok(v) => {
            let mib: u64 = v.trim().parse().map_err(|_| {
                Error::config(MEMORY_ENV, format!("`{v}` is not a whole number of MiB"))
            })?;
            if mib == 0 || mib > u64::MAX >> 20 {
                return Err(Error::config(
                    MEMORY_ENV,
                    format!(
                        "{mib} MiB: the budget must be at least 1 MiB (unset it for the default)"
                    ),
                ));
            }
            Ok(Some(mib << 20))
        }
        Err(_) => Ok(None),
    }
}

/// What a batch in host memory may use (the CPU runner, a software adapter): three quarters
/// of what the kernel reports free, or `PARAMIX_DEVICE_MEMORY_MIB`; unbounded where the
/// free memory is unknown.
pub fn host_memory_budget() -> Result<u64> {
    Ok(budget_override()?.unwrap_or_else(|| mem_available().map_or(u64::MAX, |a| a / 4 * 3)))
}

/// `bytes` for messages: B, KiB, MiB or GiB, so that a small size never reads as "0 MiB".
pub fn human_bytes(bytes: u64) -> String {
    const KIB: f64 = 1024.0;
    let b = bytes as f64;
    if bytes < 1 << 10 {
        format!("{bytes} B")
    } else if bytes < 1 << 20 {
        format!("{:.1} KiB", b / KIB)
    } else if bytes < 1 << 30 {
        format!("{:.1} MiB", b / (KIB * KIB))
    } else {
        format!("{:.1} GiB", b / (KIB * KIB * KIB))
    }
}

/// Where an allocation sized by the user lives.
#[derive(Clone, Copy)]
pub enum Memory<'a> {
    /// Host memory: the CPU runner, host-side copies of results.
    Host,
    /// One device buffer: the device's budget, and the adapter's limit on one binding.
    DeviceBinding(&'a GpuContext),
}

/// The one check between a size the user gave and an allocation: refuses `bytes` for `what`
/// beyond the budget (and for a device buffer beyond the adapter's binding limit) of
/// `memory`, naming `field` (the option or key that sized it), before anything is allocated.
pub fn check_alloc(field: &str, what: &str, bytes: u64, memory: Memory) -> Result<()> {
    let too_large = |limit: String| Error::TooLarge {
        field: field.to_string(),
        what: what.to_string(),
        need: human_bytes(bytes),
        limit,
    };
    match memory {
        Memory::Host => {
            let budget = host_memory_budget()?;
            if bytes > budget {
                return Err(too_large(format!(
                    "the host memory budget of {} ({MEMORY_ENV} or ¾ of the free memory)",
                    human_bytes(budget)
                )));
            }
        }
        Memory::DeviceBinding(ctx) => {
            if bytes > ctx.max_binding_bytes() {
                return Err(too_large(format!(
                    "the {} that {} binds in one buffer",
                    human_bytes(ctx.max_binding_bytes()),
                    ctx.summary
                )));
            }
            if bytes > ctx.memory_budget {
                return Err(too_large(format!(
                    "the device memory budget of {} on {} ({MEMORY_ENV})",
                    human_bytes(ctx.memory_budget),
                    ctx.summary
                )));
            }
        }
    }
    Ok(())
}

fn memory_budget(summary: &AdapterSummary) -> Result<u64> {
    // A software adapter allocates host memory. wgpu does not report a hardware GPU's memory
    // size; allocation failures there are caught by an out-of-memory error scope instead.
    if summary.is_software() {
        return host_memory_budget();
    }
    Ok(budget_override()?.unwrap_or(u64::MAX))
}

impl GpuContext {
    /// Opens a device on the adapter `choice` picks, with every limit the adapter offers.
    pub fn new(choice: &AdapterChoice) -> Result<Arc<Self>> {
        Self::with_features(choice, DeviceFeatures::Engine)
    }

    /// [`GpuContext::new`] with the device features `features` names.
    pub fn with_features(choice: &AdapterChoice, features: DeviceFeatures) -> Result<Arc<Self>> {
        let (instance, adapter) = pick(enumerate_adapters(), choice)?;
        let summary = AdapterSummary::of(&adapter.get_info());
        let required_features = match features {
            DeviceFeatures::Engine => wgpu::Features::empty(),
            DeviceFeatures::Shared => adapter
                .features()
                .difference(wgpu::Features::MAPPABLE_PRIMARY_BUFFERS),
        };
        let desc = wgpu::DeviceDescriptor {
            label: Some("paramix"),
            required_features,
            required_limits: adapter.limits(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        };
        let (device, queue) =
            pollster::block_on(adapter.request_device(&desc)).map_err(|e| Error::Device {
                adapter: summary.to_string(),
                msg: e.to_string(),
            })?;
        let memory_budget = memory_budget(&summary)?;
        Ok(Arc::new(Self {
            instance,
            adapter,
            device,
            queue,
            summary,
            memory_budget,
            features,
        }))
    }

    /// The context for `PARAMIX_ADAPTER` (auto when unset).
    pub fn from_env() -> Result<Arc<Self>> {
        Self::new(&AdapterChoice::from_env()?)
    }

    pub fn limits(&self) -> wgpu::Limits {
        self.device.limits()
    }

    /// Largest buffer one binding may cover.
    pub fn max_binding_bytes(&self) -> u64 {
        let l = self.limits();
        l.max_storage_buffer_binding_size.min(l.max_buffer_size)
    }

    /// Waits for all submitted work; a device loss becomes an error.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Gpu(e.to_string()))
    }
}

/// One line per adapter wgpu can see, for `paramix info`.
pub fn describe_adapters() -> Vec<(AdapterSummary, wgpu::Limits)> {
    enumerate_adapters()
        .iter()
        .map(|(_, a)| (AdapterSummary::of(&a.get_info()), a.limits()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_adapter_choices() {
        assert_eq!("GPU".parse::<AdapterChoice>().unwrap(), AdapterChoice::Gpu);
        assert_eq!(
            "software".parse::<AdapterChoice>().unwrap(),
            AdapterChoice::Software
        );
        assert_eq!(
            "auto".parse::<AdapterChoice>().unwrap(),
            AdapterChoice::Auto
        );
        assert_eq!(
            "llvmpipe".parse::<AdapterChoice>().unwrap(),
            AdapterChoice::Name("llvmpipe".into())
        );
        assert!("  ".parse::<AdapterChoice>().is_err());
    }

    #[test]
    fn no_adapter_error_names_the_package() {
        let e = pick(Vec::new(), &AdapterChoice::Gpu)
            .unwrap_err()
            .to_string();
        assert!(e.contains("mesa-vulkan-drivers"), "{e}");
    }
}
