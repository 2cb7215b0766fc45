//! Where training runs. burn 0.22 picks its backend at run time from the `Device`, so every
//! trainer asks this one place for it: burn's flex backend on the CPU (the default), or, in a
//! build with the `wgpu` feature, a GPU through wgpu (Vulkan, Metal or DX12: NVIDIA, AMD,
//! Intel and Apple cards). The training code is the same on both; only the device differs.

use crate::{Error, Result};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

/// `schedule.device` in a training config.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrainDevice {
    /// burn's flex backend (f32 on the CPU).
    #[default]
    Cpu,
    /// The best GPU wgpu finds (`CUBECL_WGPU_DEFAULT_DEVICE` overrides its choice).
    Wgpu,
}

impl TrainDevice {
    /// The device with autodiff, or an error saying what this build or machine lacks.
    pub fn autodiff(self) -> Result<Device> {
        match self {
            Self::Cpu => {
                retain_freed_memory();
                Ok(Device::flex().autodiff())
            }
            Self::Wgpu => wgpu_device().map(Device::autodiff),
        }
    }
}

#[cfg(feature = "wgpu")]
fn wgpu_device() -> Result<Device> {
    use burn::tensor::{DeviceKind, DeviceType};
    // The constructor is lazy and a machine without an adapter would fail at the first
    // tensor, deep inside burn: look for one first.
    if Device::enumerate(DeviceType::Wgpu)
        .into_iter()
        .next()
        .is_none()
    {
        return Err(Error::Config(
            "schedule.device = \"wgpu\": wgpu found no GPU adapter on this machine \
             (a Vulkan, Metal or DX12 driver is needed)"
                .into(),
        ));
    }
    Ok(Device::wgpu(DeviceKind::DefaultDevice))
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_device() -> Result<Device> {
    Err(Error::Config(
        "schedule.device = \"wgpu\" needs a build with the GPU backend: \
         cargo build --release --features train-wgpu"
            .into(),
    ))
}

/// Keeps freed memory in the process (glibc's malloc, on the CPU device).
///
/// Why: flex allocates every activation, gradient and optimizer tensor afresh, and at a batch
/// of 4096 points most are 0.3–1 MB, above glibc's threshold for serving an allocation by its
/// own `mmap`. Each step then mapped and unmapped them again, and their page faults cost as
/// much as the matrix products (LiCROM's MLP trained at ~0.6× the speed it reaches without).
/// With the threshold at 64 MB and the heap no longer trimmed below 256 MB, freed tensors are
/// reused. The process keeps up to that much memory it no longer needs; a training run peaks
/// above it anyway. Process-wide and set once; other allocators are left alone.
fn retain_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            // SAFETY: mallopt only changes malloc's tuning parameters; these two are
            // documented for any value and take effect for later allocations.
            unsafe {
                libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
                libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
            }
        });
    }
}
