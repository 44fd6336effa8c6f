//! The `[backend.comedi]` section of the daemon's config, and its static checks.
//!
//! Parsing ([`serde::Deserialize`]) and [`ComediConfig::validate`] need no device; what
//! depends on the card (subdevice types, channel counts, ranges) is checked by
//! [`ComediDaq::open`](crate::ComediDaq::open). Every error names its key, starting with
//! [`CONFIG_KEY`].

use std::path::PathBuf;

use selfsense_hal::MAX_CHANNELS;
use serde::{Deserialize, Serialize};

/// Where the daemon embeds [`ComediConfig`]; every error key starts with it.
pub const CONFIG_KEY: &str = "backend.comedi";

/// The default of [`ComediConfig::io_error_limit`].
pub const DEFAULT_IO_ERROR_LIMIT: u32 = 3;

/// The Comedi backend's config: which device, and per actuator channel which card channels
/// and which gains.
///
/// ```toml
/// [backend.comedi]
/// device = "/dev/comedi0"
/// io_error_limit = 3
///
/// [[backend.comedi.channel]]
/// hv_gain_v_per_v = 20.0     # HV amplifier: +/-10 V in, +/-200 V at the piezo
/// uo_sign = 1.0
/// uo_offset_v = 0.0
/// ai = { subdevice = 0, channel = 0, range = 0, aref = "ground" }
/// ao = { channel = 0, range = { min_v = -10.0, max_v = 10.0 } }
/// reset_do = { subdevice = 2, channel = 0 }
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComediConfig {
    /// The device node, e.g. `/dev/comedi0`.
    pub device: PathBuf,
    /// How many ticks in a row may fail their I/O before the error is fatal (the loop goes
    /// to fault, the outputs to their safe state). At least 1.
    #[serde(default = "default_io_error_limit")]
    pub io_error_limit: u32,
    /// The software-calibration file (written by `comedi_soft_calibrate`) for boards whose
    /// subdevices are software calibrated; default: comedilib's default path for the board.
    #[serde(default)]
    pub calibration_file: Option<PathBuf>,
    /// One entry per actuator channel, in the order of the HAL's channel indices.
    pub channel: Vec<ChannelConfig>,
}

fn default_io_error_limit() -> u32 {
    DEFAULT_IO_ERROR_LIMIT
}

/// The card channels and gains of one actuator channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelConfig {
    /// The analog input that samples the charge-amplifier output U_o.
    pub ai: AnalogConfig,
    /// The analog output that drives the HV amplifier's input.
    pub ao: AnalogConfig,
    /// The digital output line of the charge-amplifier reset relay, if any.
    #[serde(default)]
    pub reset_do: Option<DigitalConfig>,
    /// Gain of the HV amplifier, volts at the piezo per volt at its input (the paper's
    /// amplifier gives up to +/-200 V from +/-10 V: 20). Non-zero; negative if it inverts.
    pub hv_gain_v_per_v: f64,
    /// Sign of the charge-amplifier path: +1, or -1 if the path to the card inverts U_o.
    #[serde(default = "default_sign")]
    pub uo_sign: f64,
    /// Offset of the charge-amplifier path: the card's reading, volts, when U_o = 0.
    /// The backend reports `U_o = uo_sign * (v_card - uo_offset_v)`.
    #[serde(default)]
    pub uo_offset_v: f64,
}

fn default_sign() -> f64 {
    1.0
}

/// One analog channel of the card.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnalogConfig {
    /// Subdevice index; default: the card's first subdevice of the right type (AI or AO).
    #[serde(default)]
    pub subdevice: Option<u32>,
    /// Channel within the subdevice.
    pub channel: u32,
    /// The range: an index into the channel's range table, or volts (the narrowest range
    /// of the card that contains them is chosen, as `comedi_find_range` does). Default 0.
    #[serde(default)]
    pub range: RangeSpec,
    /// Analog reference. Default `ground`.
    #[serde(default)]
    pub aref: Aref,
}

/// How a config names a range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum RangeSpec {
    /// An index into the channel's range table (`comedi_get_range`).
    Index(u32),
    /// The narrowest voltage range that contains `[min_v, max_v]`.
    Volts {
        /// Lowest voltage that must be in range.
        min_v: f64,
        /// Highest voltage that must be in range.
        max_v: f64,
    },
}

impl Default for RangeSpec {
    fn default() -> Self {
        Self::Index(0)
    }
}

/// Comedi's analog references (`AREF_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Aref {
    /// `AREF_GROUND`: single-ended against analog ground.
    #[default]
    Ground,
    /// `AREF_COMMON`: single-ended against a common reference.
    Common,
    /// `AREF_DIFF`: differential.
    Diff,
    /// `AREF_OTHER`: board specific.
    Other,
}

impl Aref {
    /// The `AREF_*` code.
    pub const fn code(self) -> u32 {
        match self {
            Self::Ground => 0,
            Self::Common => 1,
            Self::Diff => 2,
            Self::Other => 3,
        }
    }

    /// The config spelling.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Ground => "ground",
            Self::Common => "common",
            Self::Diff => "diff",
            Self::Other => "other",
        }
    }
}

/// One digital output line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DigitalConfig {
    /// Subdevice index; default: the card's first DIO subdevice, else its first DO.
    #[serde(default)]
    pub subdevice: Option<u32>,
    /// Line within the subdevice.
    pub channel: u32,
    /// The relay closes when the line is low (default: when it is high).
    #[serde(default)]
    pub active_low: bool,
}

/// A config value that is wrong, with the key that holds it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct ConfigError {
    /// The full key, e.g. `backend.comedi.channel[0].ai.range`.
    pub key: String,
    /// What is wrong, and what would be right.
    pub message: String,
}

impl ConfigError {
    /// An error for `key` (relative to [`CONFIG_KEY`]).
    pub fn new(key: impl AsRef<str>, message: impl Into<String>) -> Self {
        Self {
            key: full_key(key.as_ref()),
            message: message.into(),
        }
    }
}

/// `backend.comedi.<key>`.
pub fn full_key(key: &str) -> String {
    if key.is_empty() {
        CONFIG_KEY.to_owned()
    } else {
        format!("{CONFIG_KEY}.{key}")
    }
}

impl ComediConfig {
    /// Checks what can be checked without the device: channel count, gains, signs, offsets,
    /// ranges, and that no card channel serves two actuator channels.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.channel.is_empty() || self.channel.len() > MAX_CHANNELS {
            return Err(ConfigError::new(
                "channel",
                format!(
                    "{} channels configured; give 1 to {MAX_CHANNELS} [[{CONFIG_KEY}.channel]] entries",
                    self.channel.len()
                ),
            ));
        }
        if self.io_error_limit == 0 {
            return Err(ConfigError::new(
                "io_error_limit",
                "must be at least 1 (the number of failed ticks in a row that put the loop in fault)",
            ));
        }
        if self.device.as_os_str().is_empty() {
            return Err(ConfigError::new(
                "device",
                "empty; give e.g. \"/dev/comedi0\"",
            ));
        }
        for (i, ch) in self.channel.iter().enumerate() {
            let k = |s: &str| format!("channel[{i}].{s}");
            if !ch.hv_gain_v_per_v.is_finite() || ch.hv_gain_v_per_v == 0.0 {
                return Err(ConfigError::new(
                    k("hv_gain_v_per_v"),
                    format!(
                        "{} is not a usable gain; give the HV amplifier's volts out per volt in (e.g. 20)",
                        ch.hv_gain_v_per_v
                    ),
                ));
            }
            if ch.uo_sign != 1.0 && ch.uo_sign != -1.0 {
                return Err(ConfigError::new(
                    k("uo_sign"),
                    format!("{} must be 1 or -1", ch.uo_sign),
                ));
            }
            if !ch.uo_offset_v.is_finite() {
                return Err(ConfigError::new(k("uo_offset_v"), "must be finite"));
            }
            for (name, a) in [("ai", &ch.ai), ("ao", &ch.ao)] {
                if let RangeSpec::Volts { min_v, max_v } = a.range {
                    if !(min_v.is_finite() && max_v.is_finite() && min_v < max_v) {
                        return Err(ConfigError::new(
                            k(&format!("{name}.range")),
                            format!("[{min_v}, {max_v}] V is not a range: need min_v < max_v"),
                        ));
                    }
                }
            }
            for (j, other) in self.channel.iter().enumerate().take(i) {
                for (name, label, role, mine, theirs) in [
                    ("ao", "AO", "output", &ch.ao, &other.ao),
                    ("ai", "AI", "input", &ch.ai, &other.ai),
                ] {
                    if same_analog(mine, theirs) {
                        return Err(ConfigError::new(
                            k(&format!("{name}.channel")),
                            format!(
                                "{label} channel {} is already channel[{j}]'s {role}",
                                mine.channel
                            ),
                        ));
                    }
                }
                if let (Some(a), Some(b)) = (&ch.reset_do, &other.reset_do) {
                    if a.subdevice == b.subdevice && a.channel == b.channel {
                        return Err(ConfigError::new(
                            k("reset_do.channel"),
                            format!(
                                "DO line {} is already channel[{j}]'s reset relay",
                                a.channel
                            ),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

fn same_analog(a: &AnalogConfig, b: &AnalogConfig) -> bool {
    a.subdevice == b.subdevice && a.channel == b.channel
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"
        device = "/dev/comedi0"

        [[channel]]
        hv_gain_v_per_v = 20.0
        uo_sign = -1
        uo_offset_v = 0.05
        ai = { subdevice = 0, channel = 0, range = 0, aref = "diff" }
        ao = { channel = 0, range = { min_v = -10.0, max_v = 10.0 } }
        reset_do = { subdevice = 2, channel = 0 }

        [[channel]]
        hv_gain_v_per_v = 20.0
        ai = { channel = 1 }
        ao = { channel = 1 }
    "#;

    fn example() -> ComediConfig {
        toml::from_str(EXAMPLE).expect("example parses")
    }

    #[test]
    fn example_parses_with_defaults() {
        let c = example();
        assert_eq!(c.io_error_limit, DEFAULT_IO_ERROR_LIMIT);
        assert_eq!(c.channel.len(), 2);
        assert_eq!(c.channel[0].uo_sign, -1.0);
        assert_eq!(c.channel[0].ai.aref, Aref::Diff);
        assert_eq!(c.channel[0].ai.range, RangeSpec::Index(0));
        assert_eq!(
            c.channel[0].ao.range,
            RangeSpec::Volts {
                min_v: -10.0,
                max_v: 10.0
            }
        );
        assert_eq!(c.channel[1].uo_sign, 1.0);
        assert_eq!(c.channel[1].ai.subdevice, None);
        assert_eq!(c.channel[1].ai.aref, Aref::Ground);
        assert!(c.channel[1].reset_do.is_none());
        c.validate().expect("example is valid");
    }

    #[test]
    fn errors_name_the_key() {
        let mut c = example();
        c.channel[1].uo_sign = 0.5;
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "backend.comedi.channel[1].uo_sign");

        let mut c = example();
        c.channel[0].ao.range = RangeSpec::Volts {
            min_v: 5.0,
            max_v: -5.0,
        };
        assert_eq!(
            c.validate().unwrap_err().key,
            "backend.comedi.channel[0].ao.range"
        );

        let mut c = example();
        c.channel[1].hv_gain_v_per_v = 0.0;
        assert_eq!(
            c.validate().unwrap_err().key,
            "backend.comedi.channel[1].hv_gain_v_per_v"
        );

        let mut c = example();
        c.channel[1].ao.channel = 0;
        c.channel[1].ao.subdevice = None;
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "backend.comedi.channel[1].ao.channel");
        assert!(e.message.contains("channel[0]"), "{e}");

        let mut c = example();
        c.io_error_limit = 0;
        assert_eq!(
            c.validate().unwrap_err().key,
            "backend.comedi.io_error_limit"
        );

        let mut c = example();
        c.channel.clear();
        assert_eq!(c.validate().unwrap_err().key, "backend.comedi.channel");
    }

    #[test]
    fn unknown_keys_are_refused() {
        let text = EXAMPLE.replace("uo_offset_v = 0.05", "uo_ofset_v = 0.05");
        let e = toml::from_str::<ComediConfig>(&text).unwrap_err();
        assert!(e.to_string().contains("uo_ofset_v"), "{e}");
    }

    #[test]
    fn aref_codes_are_comedis() {
        use selfsense_comedi_sys as sys;
        assert_eq!(Aref::Ground.code(), sys::AREF_GROUND);
        assert_eq!(Aref::Common.code(), sys::AREF_COMMON);
        assert_eq!(Aref::Diff.code(), sys::AREF_DIFF);
        assert_eq!(Aref::Other.code(), sys::AREF_OTHER);
    }
}
