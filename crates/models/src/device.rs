//! Backend selection: the crate takes a `&Device` everywhere; these helpers pick one. (The
//! trainer derives its autodiff device from the one given: cgd-train.)

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

/// The default CPU device: Burn's pure-Rust `flex` backend.
pub fn default_device() -> Device {
    Device::flex()
}

/// Which compiled-in CPU backend to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendChoice {
    /// Burn's flex backend (default).
    #[default]
    Flex,
    /// Burn's ndarray backend (crate feature `ndarray`).
    #[cfg(feature = "ndarray")]
    Ndarray,
}

impl BackendChoice {
    /// The inference device for this backend (no autodiff).
    pub fn device(self) -> Device {
        match self {
            BackendChoice::Flex => Device::flex(),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            BackendChoice::Ndarray => Device::ndarray(),
        }
    }
}
