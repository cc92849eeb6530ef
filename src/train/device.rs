//! Where `grasp train` runs its steps: burn-flex on the CPU (the default), burn-ndarray, or one of
//! burn's GPU backends when the build has its cargo feature (`wgpu`, `cuda`; off by default).

use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A device to train on. The recipe, the checkpoints and the bundle are the same on every one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainDevice {
    /// burn-flex: pure Rust on the CPU's cores.
    #[default]
    Flex,
    /// burn-ndarray on the CPU, kept working.
    Ndarray,
    /// burn's wgpu backend: the GPU wgpu picks (Vulkan, Metal or DX12; `CUBECL_WGPU_DEFAULT_DEVICE`
    /// overrides), or a software Vulkan such as lavapipe on a machine without one.
    Wgpu,
    /// burn's CUDA backend, GPU 0 (NVIDIA; the driver is loaded at run time).
    Cuda,
}

/// A device this build cannot train on.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DeviceError {
    #[error(
        "--device {0}: this build has no {0} backend; build it with `--features {0}` (cargo run --features {0} -- train ...)"
    )]
    NotBuilt(&'static str),
}

impl TrainDevice {
    pub const ALL: [Self; 4] = [Self::Flex, Self::Ndarray, Self::Wgpu, Self::Cuda];

    pub fn name(self) -> &'static str {
        match self {
            Self::Flex => "flex",
            Self::Ndarray => "ndarray",
            Self::Wgpu => "wgpu",
            Self::Cuda => "cuda",
        }
    }

    /// Whether this build has the backend (its cargo feature).
    pub fn built(self) -> bool {
        self.burn_device().is_ok()
    }

    /// The burn device, without autodiff (training adds it).
    pub fn burn_device(self) -> Result<Device, DeviceError> {
        match self {
            Self::Flex => Ok(Device::flex()),
            // Upstream deprecates burn-ndarray in favour of flex; it stays selectable on purpose.
            #[allow(deprecated)]
            Self::Ndarray => Ok(Device::ndarray()),
            #[cfg(feature = "wgpu")]
            Self::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[cfg(feature = "cuda")]
            Self::Cuda => Ok(Device::cuda(0usize)),
            #[allow(unreachable_patterns)] // every backend built
            other => Err(DeviceError::NotBuilt(other.name())),
        }
    }
}

impl std::str::FromStr for TrainDevice {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|d| d.name() == s)
            .ok_or_else(|| format!("no device `{s}` (flex, ndarray, wgpu, cuda)"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cpu_devices_are_always_built_and_the_others_follow_the_features() {
        assert!(TrainDevice::Flex.built() && TrainDevice::Ndarray.built());
        assert_eq!(TrainDevice::Wgpu.built(), cfg!(feature = "wgpu"));
        assert_eq!(TrainDevice::Cuda.built(), cfg!(feature = "cuda"));
        if !cfg!(feature = "cuda") {
            let e = TrainDevice::Cuda.burn_device().unwrap_err().to_string();
            assert!(e.contains("--features cuda"), "{e}");
        }
    }
}
