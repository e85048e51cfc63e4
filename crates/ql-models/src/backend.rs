//! Run-time backend choice: the library takes a [`Device`]; binaries pick one by name.
//!
//! Each backend is a cargo feature of this crate: `flex` (burn 0.22's pure-Rust CPU backend,
//! the default), `ndarray` (deprecated upstream in 0.22, kept for comparison) and `wgpu` (any
//! Vulkan, Metal or DX12 GPU through WGSL shaders; Mesa's lavapipe on a CPU-only machine).

use burn::tensor::Device;

use crate::ModelError;

/// A burn backend this crate can run on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Backend {
    /// `Device::flex()`: pure-Rust CPU, multi-threaded with rayon.
    Flex,
    /// `Device::ndarray()`: the ndarray CPU backend.
    NdArray,
    /// `Device::wgpu(DefaultDevice)`: the wgpu GPU backend on its WGSL path.
    Wgpu,
}

impl Backend {
    /// Every backend, in the order tables list them.
    pub const ALL: [Backend; 3] = [Backend::Flex, Backend::NdArray, Backend::Wgpu];

    /// The name used on command lines and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Backend::Flex => "flex",
            Backend::NdArray => "ndarray",
            Backend::Wgpu => "wgpu",
        }
    }

    /// Parses a backend name.
    ///
    /// # Errors
    /// [`ModelError::Backend`] for an unknown name.
    pub fn from_name(name: &str) -> Result<Self, ModelError> {
        Self::ALL.into_iter().find(|b| b.name() == name).ok_or_else(|| ModelError::Backend {
            name: name.to_owned(),
            message: "unknown backend; expected flex, ndarray or wgpu".to_owned(),
        })
    }

    /// Whether this build has the backend's cargo feature.
    pub fn is_enabled(self) -> bool {
        match self {
            Backend::Flex => cfg!(feature = "flex"),
            Backend::NdArray => cfg!(feature = "ndarray"),
            Backend::Wgpu => cfg!(feature = "wgpu"),
        }
    }

    /// The backends this build includes.
    pub fn enabled() -> Vec<Backend> {
        Self::ALL.into_iter().filter(|b| b.is_enabled()).collect()
    }

    /// The backend's device (without autodiff; call `.autodiff()` on it to train).
    ///
    /// The wgpu device is lazy: a machine without an adapter fails at its first tensor. Its
    /// graphics API is wgpu's automatic choice, which on Linux falls back to OpenGL when Vulkan
    /// has no adapter; with Mesa's OpenGL (llvmpipe) that ran the backend-parity test's model
    /// not at all (it hung), so that test asks for Vulkan explicitly
    /// (`Device::wgpu_options().graphics_api(WgpuBackend::Vulkan)`).
    ///
    /// # Errors
    /// [`ModelError::Backend`] if this build lacks the backend's feature.
    pub fn device(self) -> Result<Device, ModelError> {
        match self {
            #[cfg(feature = "flex")]
            Backend::Flex => Ok(Device::flex()),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)] // ndarray is deprecated upstream; kept on purpose (see the module doc)
            Backend::NdArray => Ok(Device::ndarray()),
            #[cfg(feature = "wgpu")]
            Backend::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[allow(unreachable_patterns)]
            other => Err(ModelError::Backend {
                name: other.name().to_owned(),
                message: format!("this build lacks the `{}` feature of ql-models", other.name()),
            }),
        }
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
