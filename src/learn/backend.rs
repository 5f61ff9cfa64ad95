//! Which burn backend trains and evaluates: `flex` (CPU, always built), or a GPU backend when
//! khfarm is built with its cargo feature (`gpu-vulkan`: burn's wgpu/cubecl backend on Vulkan;
//! `gpu-cuda`: burn's CUDA backend).

pub use burn::tensor::Device;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
pub enum Backend {
    /// burn's flex CPU backend.
    Flex,
    /// burn's wgpu backend on Vulkan (build with `--features gpu-vulkan`).
    Vulkan,
    /// burn's CUDA backend (build with `--features gpu-cuda`).
    Cuda,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Flex => "burn 0.22.1 flex (CPU)",
            Backend::Vulkan => "burn 0.22.1 wgpu (Vulkan)",
            Backend::Cuda => "burn 0.22.1 cuda",
        }
    }

    /// The device, or a one-line reason when this build lacks the backend.
    pub fn device(self) -> anyhow::Result<Device> {
        match self {
            Backend::Flex => {
                crate::memory::keep_freed_buffers();
                Ok(Device::flex())
            }
            Backend::Vulkan => {
                #[cfg(feature = "gpu-vulkan")]
                return Ok(Device::vulkan(burn::tensor::DeviceKind::DefaultDevice));
                #[cfg(not(feature = "gpu-vulkan"))]
                anyhow::bail!("this khfarm was built without the Vulkan backend; rebuild with `cargo build --release --features gpu-vulkan`")
            }
            Backend::Cuda => {
                #[cfg(feature = "gpu-cuda")]
                return Ok(Device::cuda(0));
                #[cfg(not(feature = "gpu-cuda"))]
                anyhow::bail!("this khfarm was built without the CUDA backend; rebuild with `cargo build --release --features gpu-cuda`")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flex_is_always_there_and_missing_backends_say_how_to_build_them() {
        assert!(Backend::Flex.device().is_ok());
        #[cfg(not(feature = "gpu-cuda"))]
        assert!(Backend::Cuda
            .device()
            .unwrap_err()
            .to_string()
            .contains("--features gpu-cuda"));
    }
}
