//! The compute backend, chosen at run time: burn's flex CPU backend by
//! default, wgpu where the `wgpu` feature is built and a GPU is present.

use burn::prelude::*;

/// Which burn backend runs the policy: the protocol's type, since a worker
/// announces it and jobs may require one.
pub use ata_common::protocol::Backend;

#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    #[error(
        "this ata-worker was built without the wgpu backend: rebuild with `cargo build --release -p ata-worker --features wgpu`"
    )]
    WgpuNotBuilt,
    #[error("no wgpu device could be opened: {0}")]
    Wgpu(String),
}

/// The (non-autodiff) device of `backend`.
pub fn device(backend: Backend) -> Result<Device, DeviceError> {
    match backend {
        Backend::Cpu => Ok(Device::flex()),
        Backend::Wgpu => wgpu_device(),
    }
}

/// The adapter `--device` asked for, set once at start-up (see [`choose`]).
static CHOICE: std::sync::OnceLock<String> = std::sync::OnceLock::new();

/// Which adapter the wgpu backend opens for this process: `default` (wgpu's
/// choice: a discrete GPU first), `N` (the N-th discrete GPU, from 0) or
/// part of an adapter's name (`llvmpipe`, `H100`). The first call wins.
pub fn choose(spec: &str) {
    let _ = CHOICE.set(spec.to_owned());
}

#[cfg(feature = "wgpu")]
fn wgpu_device() -> Result<Device, DeviceError> {
    open_wgpu(CHOICE.get().map_or("default", String::as_str))
}

/// The wgpu device that `spec` (as [`choose`] takes it) names.
#[cfg(feature = "wgpu")]
pub fn open_wgpu(spec: &str) -> Result<Device, DeviceError> {
    use burn::tensor::DeviceKind;
    // wgpu registers an adapter's runtime once per process and refuses a
    // second registration ("Service already initialized"), while a worker
    // opens its device for every job: each kind is opened once and kept.
    static OPENED: std::sync::Mutex<Vec<(String, Result<Device, String>)>> =
        std::sync::Mutex::new(Vec::new());
    let open = |kind: DeviceKind| {
        let key = format!("{kind:?}");
        let mut opened = OPENED.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, got)) = opened.iter().find(|(k, _)| *k == key) {
            return got.clone().map_err(DeviceError::Wgpu);
        }
        let got = Device::wgpu_options()
            .device_kind(kind)
            .init()
            .map_err(|e| e.to_string());
        opened.push((key, got.clone()));
        got.map_err(DeviceError::Wgpu)
    };
    if spec == "default" {
        return open(DeviceKind::DefaultDevice);
    }
    if let Ok(n) = spec.parse::<usize>() {
        return open(DeviceKind::DiscreteGpu(n))
            .map_err(|e| DeviceError::Wgpu(format!("--device {n} (discrete GPU {n}): {e}")));
    }
    // By name: every adapter this machine has, in wgpu's kinds.
    let kinds = (0..8)
        .map(DeviceKind::DiscreteGpu)
        .chain((0..4).map(DeviceKind::IntegratedGpu))
        .chain((0..2).map(DeviceKind::VirtualGpu))
        .chain([DeviceKind::Cpu]);
    let wanted = spec.to_lowercase();
    let mut seen = Vec::new();
    for kind in kinds {
        let Ok(device) = open(kind) else { continue };
        let Some(name) = device.identity().map(|i| i.name) else {
            continue;
        };
        if name.to_lowercase().contains(&wanted) {
            return Ok(device);
        }
        seen.push(name);
    }
    Err(DeviceError::Wgpu(format!(
        "no adapter named like {spec:?}; this machine has: {}",
        if seen.is_empty() {
            "none".to_owned()
        } else {
            seen.join(", ")
        }
    )))
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_device() -> Result<Device, DeviceError> {
    Err(DeviceError::WgpuNotBuilt)
}

/// A line saying which device was got, for logs and reports.
pub fn describe(device: &Device) -> String {
    #[cfg(feature = "wgpu")]
    if let Some(identity) = device.identity() {
        return format!(
            "wgpu ({}, kernels for {})",
            identity.name, identity.fingerprint
        );
    }
    // burn names it `Device<Flex(Cpu)>`; say it as a user would, with the
    // instruction sets its kernels run on here: macerator's SIMD level (the
    // fused kernels and burn-flex's own dispatch on it, so workers at two
    // levels need not agree to the bit; the run log's worker events say
    // which arithmetic made each result) and the products' tile (the same
    // bits either way).
    let name = format!("{device:?}");
    if name.contains("Flex") {
        format!("cpu (burn flex; {})", cpu_kernels())
    } else {
        name
    }
}

/// The class of arithmetic the CPU kernels compute in here, for the
/// worker's hello: CPUs of one class give the same bytes for the same job
/// at any thread count. AVX2 with FMA (`V3`) and AVX-512 (`V4`) are one
/// class, `x86-64-v3`: tests/e2e/simd.rs runs a demonstration dataset and
/// a training natively and under qemu as a Haswell and compares them byte
/// for byte. SSE4.2 without FMA (`V2`, qemu's SandyBridge) gives other
/// bytes (burn-flex's own kernels: ours round every fused multiply-add
/// once on any CPU), so it is a class of its own, as is every other level.
pub fn cpu_arithmetic() -> String {
    let level = format!("{:?}", macerator::Arch::detect());
    match level.as_str() {
        "V3" | "V4" | "V4FP16" => "x86-64-v3".into(),
        "V2" => "x86-64-v2".into(),
        other => format!("{}-{}", std::env::consts::ARCH, other.to_lowercase()),
    }
}

/// The class of arithmetic `device` computes in, where the worker knows
/// it: the CPU's ([`cpu_arithmetic`]); none for a GPU.
pub fn arithmetic(device: &Device) -> Option<String> {
    format!("{device:?}").contains("Flex").then(cpu_arithmetic)
}

/// The CPU kernels' instruction sets on this machine, e.g. `SIMD V3,
/// products avx2+fma`.
pub fn cpu_kernels() -> String {
    let level = format!("{:?}", macerator::Arch::detect());
    let products = if super::gemm::has_avx2_fma() {
        "avx2+fma"
    } else {
        "portable"
    };
    format!(
        "SIMD {level}, products {products}, arithmetic {}",
        cpu_arithmetic()
    )
}
