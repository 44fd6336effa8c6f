//! The plant's errors: building or reconfiguring it ([`PlantError`]), and the injected
//! faults of an exchange ([`ExchangeError`]).

use selfsense_hal::{ErrorKind, MAX_CHANNELS};

/// Building or reconfiguring the plant failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// A parameter is out of its domain. `key` is its path inside the `[plant]` table
    /// (prefixed with `channels[i].` when the plant has several channels).
    #[error("invalid plant parameter `{key}`: {reason}")]
    Invalid {
        /// Path of the offending key, e.g. `hysteresis.thresholds_v[3]`.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The number of channels is not 1 to [`MAX_CHANNELS`].
    #[error("the simulated plant serves 1 to {max} channels, {given} were given", max = MAX_CHANNELS)]
    ChannelCount {
        /// How many parameter sets were given.
        given: usize,
    },
    /// The sample rate is not positive and finite.
    #[error("the sample rate must be positive and finite, is {hz} Hz")]
    SampleRate {
        /// The rate given, Hz.
        hz: f64,
    },
    /// A channel index beyond the plant's channels.
    #[error("plant channel {channel} does not exist (the plant has {channels})")]
    NoSuchChannel {
        /// The index asked for.
        channel: usize,
        /// How many channels the plant has.
        channels: usize,
    },
}

/// A failure of the simulated plant's [`Daq::exchange`](selfsense_hal::Daq::exchange) (an
/// injected fault). `Copy`, no allocation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ExchangeError {
    /// The ADC read of `channel` failed at `tick`; its input was left unchanged.
    #[error("simulated ADC read error on channel {channel} at tick {tick}")]
    AdcRead {
        /// Channel index.
        channel: u8,
        /// Exchange tick.
        tick: u64,
    },
    /// The DAC write of `channel` failed at `tick`; the DAC holds its previous code.
    #[error("simulated DAC write error on channel {channel} at tick {tick}")]
    DacWrite {
        /// Channel index.
        channel: u8,
        /// Exchange tick.
        tick: u64,
    },
}

impl selfsense_hal::Error for ExchangeError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::AdcRead { .. } => ErrorKind::Read,
            Self::DacWrite { .. } => ErrorKind::Write,
        }
    }
}
