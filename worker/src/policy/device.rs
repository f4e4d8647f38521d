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

#[cfg(feature = "wgpu")]
fn wgpu_device() -> Result<Device, DeviceError> {
    Device::wgpu_options()
        .device_kind(burn::tensor::DeviceKind::DefaultDevice)
        .init()
        .map_err(|e| DeviceError::Wgpu(e.to_string()))
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_device() -> Result<Device, DeviceError> {
    Err(DeviceError::WgpuNotBuilt)
}

/// A line saying which device was got, for logs and reports.
pub fn describe(device: &Device) -> String {
    #[cfg(feature = "wgpu")]
    if let Some(identity) = device.identity() {
        return format!("wgpu ({})", identity.name);
    }
    // burn names it `Device<Flex(Cpu)>`; say it as a user would.
    let name = format!("{device:?}");
    if name.contains("Flex") {
        "cpu (burn flex)".to_owned()
    } else {
        name
    }
}
