//! Which Burn backend computes: the one place where a device is opened (`--device flex|wgpu|cuda`).
//!
//! Every model op is written once against Burn's dispatch tensors, so a device is the whole choice. On Flex the
//! ssc-sparse rulebook kernels and the fused class statistics take their fast paths; on a GPU backend they take
//! their composed paths (select, matmul, select_assign), which the wgpu tests compare against Flex.

use burn::prelude::Device;

/// A backend to compute on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Compute {
    /// Burn's CPU backend, with its threads and SIMD (always built).
    #[default]
    Flex,
    /// Burn's wgpu backend: Vulkan, Metal or DX12, or Mesa's lavapipe (Vulkan on the CPU) where there is no GPU.
    /// Cargo feature `wgpu`.
    Wgpu,
    /// Burn's CUDA backend. Cargo feature `cuda`, which cannot be built without network access (`docs/gpu.md`).
    Cuda,
}

/// Why a device could not be opened.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum ComputeError {
    /// The binary was built without the backend.
    #[error(
        "--device {0}: this monomrn was built without the `{0}` cargo feature (cargo build --release --features {0})"
    )]
    NotBuilt(&'static str),
    /// The backend is built but no adapter answered.
    #[error(
        "--device wgpu: no wgpu adapter ({0}); a machine without a GPU needs Mesa's lavapipe (scripts/install-lavapipe.sh)"
    )]
    NoAdapter(String),
}

/// An opened device and what it runs on.
#[derive(Debug, Clone)]
pub struct OpenDevice {
    /// The device tensors are created on.
    pub device: Device,
    /// The adapter, for reports: "Flex (CPU)", or the wgpu adapter's name and API.
    pub adapter: String,
}

impl Compute {
    /// Opens the device. A wgpu runtime can be initialised once per process, so the first opening is kept and
    /// later ones share it.
    ///
    /// # Errors
    /// [`ComputeError`]: the backend is not built in, or no adapter was found.
    pub fn open(self) -> Result<OpenDevice, ComputeError> {
        match self {
            Compute::Flex => Ok(OpenDevice {
                device: Device::flex(),
                adapter: "Flex (CPU)".into(),
            }),
            Compute::Wgpu => open_wgpu(),
            Compute::Cuda => open_cuda(),
        }
    }
}

/// The autodiff device a training step runs on, on top of `device` (which may already be one).
///
/// With `recompute`, the outputs of elementwise ops (activations, sums, products by scalars: the ops Burn
/// marks memory-bound) are not kept for the backward pass but recomputed there from the nearest kept tensor
/// (Burn's balanced gradient checkpointing). Convolutions still keep their inputs, so only cheap ops run
/// twice; the gradients are the same, and a training step holds about a quarter less memory
/// (docs/performance.md, Memory).
pub fn training_device(device: &Device, recompute: bool) -> Device {
    let device = device.clone().autodiff();
    if recompute {
        device.gradient_checkpointing()
    } else {
        device
    }
}

#[cfg(feature = "wgpu")]
fn open_wgpu() -> Result<OpenDevice, ComputeError> {
    use std::sync::OnceLock;
    static OPENED: OnceLock<Result<OpenDevice, ComputeError>> = OnceLock::new();
    OPENED
        .get_or_init(|| {
            let (device, setup) = Device::wgpu_options()
                .init_with_setup()
                .map_err(|e| ComputeError::NoAdapter(e.to_string()))?;
            let info = setup.adapter.get_info();
            Ok(OpenDevice {
                device,
                adapter: format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type),
            })
        })
        .clone()
}

#[cfg(not(feature = "wgpu"))]
fn open_wgpu() -> Result<OpenDevice, ComputeError> {
    Err(ComputeError::NotBuilt("wgpu"))
}

#[cfg(feature = "cuda")]
fn open_cuda() -> Result<OpenDevice, ComputeError> {
    Ok(OpenDevice {
        device: Device::cuda(0),
        adapter: "CUDA device 0".into(),
    })
}

#[cfg(not(feature = "cuda"))]
fn open_cuda() -> Result<OpenDevice, ComputeError> {
    Err(ComputeError::NotBuilt("cuda"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flex_always_opens_and_missing_backends_say_how_to_build_them() {
        assert_eq!(Compute::Flex.open().unwrap().adapter, "Flex (CPU)");
        #[cfg(not(feature = "cuda"))]
        {
            let e = Compute::Cuda.open().unwrap_err().to_string();
            assert!(e.contains("--features cuda"), "{e}");
        }
        #[cfg(not(feature = "wgpu"))]
        {
            let e = Compute::Wgpu.open().unwrap_err().to_string();
            assert!(e.contains("--features wgpu"), "{e}");
        }
    }
}
