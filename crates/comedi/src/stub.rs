//! The backend in a build without the `hardware` feature: same names, every open fails
//! with [`OpenError::Unsupported`].

use std::path::Path;

use selfsense_hal::{Daq, ErrorType, Inputs, Outputs};

use crate::config::ComediConfig;
use crate::error::{ComediError, OpenError};
use crate::report::ProbeReport;

/// The Comedi backend. This build has no Comedi support: [`ComediDaq::open`] always fails
/// and no value of this type can exist.
#[derive(Debug)]
pub struct ComediDaq {
    never: core::convert::Infallible,
}

impl ComediDaq {
    /// Always [`OpenError::Unsupported`] in this build (after checking the config, so that
    /// config errors still show). RT-safe: no.
    pub fn open(config: &ComediConfig, _u_max_v: f64) -> Result<Self, OpenError> {
        config.validate()?;
        Err(OpenError::Unsupported)
    }
}

impl ErrorType for ComediDaq {
    type Error = ComediError;
}

impl Daq for ComediDaq {
    fn channels(&self) -> usize {
        match self.never {}
    }

    fn exchange(&mut self, _outputs: &Outputs, _inputs: &mut Inputs) -> Result<(), ComediError> {
        match self.never {}
    }
}

/// Always [`OpenError::Unsupported`] in this build.
pub fn write_safe_outputs(config: &ComediConfig) -> Result<(), OpenError> {
    ComediDaq::open(config, 0.0).map(drop)
}

/// Always [`OpenError::Unsupported`] in this build.
pub fn probe(_device: &Path) -> Result<ProbeReport, OpenError> {
    Err(OpenError::Unsupported)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_says_the_build_lacks_comedi() {
        let config: ComediConfig = toml::from_str(
            "device = \"/dev/comedi0\"\n[[channel]]\nhv_gain_v_per_v = 20.0\nai = { channel = 0 }\nao = { channel = 0 }\n",
        )
        .expect("parses");
        let e = ComediDaq::open(&config, 150.0).unwrap_err();
        assert!(matches!(e, OpenError::Unsupported));
        assert!(
            e.to_string().contains("built without Comedi support"),
            "{e}"
        );
        assert!(matches!(
            probe(Path::new("/dev/comedi0")),
            Err(OpenError::Unsupported)
        ));
    }
}
