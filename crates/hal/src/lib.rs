//! The hardware abstraction layer of selfsense.
//! No workspace dependencies (the backends `plant` and `comedi` depend on it).
//! [`Daq::exchange`] and [`Daq::safe_state`] are called on the RT thread.
//!
//! One trait, [`Daq`], stands between the real-time loop and a data-acquisition
//! backend: the simulated plant (`selfsense-plant`) or a Comedi card
//! (`selfsense-comedi`). The trait does I/O only; opening a device, choosing
//! channels, ranges and calibration belong to each backend's constructor.
//!
//! # Units
//! Everything crossing this trait is physical and in SI: the voltage on the
//! piezo in volts (after the HV amplifier), the charge-amplifier output in volts.
//! Each backend converts to and from its own codes and gains. The voltage clamp
//! and slew limit are applied *before* [`Daq::exchange`] by the loop's output
//! stage; a backend must still make an out-of-range code impossible.
//!
//! # For users of the trait
//! Call [`Daq::exchange`] once per tick, at the tick instant: it samples the inputs that
//! this tick's observer will use, then writes the outputs the previous tick computed, as
//! one transaction (see `docs/observer-spec.md` for the indexing).
//! Call [`Daq::safe_state`] to put every output at 0 V at the piezo.
//!
//! # For implementers
//! `exchange` and `safe_state` are real-time calls: they must not allocate,
//! lock, log or block beyond the device I/O itself (RT-safe: yes). Report
//! failures through an error whose [`Error::kind`] generic code can react to.
#![forbid(unsafe_code)]

use core::fmt::Debug;

/// The largest number of actuator channels one backend can serve.
pub const MAX_CHANNELS: usize = 8;

/// What one tick samples from the hardware.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inputs {
    /// Charge-amplifier output U_o of each actuator channel, volts.
    pub uo_volts: [f64; MAX_CHANNELS],
}

impl Default for Inputs {
    fn default() -> Self {
        Self {
            uo_volts: [0.0; MAX_CHANNELS],
        }
    }
}

/// What one tick writes to the hardware.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outputs {
    /// Voltage U wanted at each piezo (after the HV amplifier), volts.
    pub u_volts: [f64; MAX_CHANNELS],
    /// Charge-amplifier reset relay of each channel: bit `i` closed means
    /// channel `i`'s feedback capacitor is being discharged.
    pub reset_relays: u8,
}

impl Default for Outputs {
    fn default() -> Self {
        Self {
            u_volts: [0.0; MAX_CHANNELS],
            reset_relays: 0,
        }
    }
}

/// The kinds of failure generic code reacts to.
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorKind {
    /// An input could not be read this tick.
    Read,
    /// An output could not be written this tick.
    Write,
    /// A sampled value is at the converter's or amplifier's limit.
    Saturated,
    /// The device is gone or no longer answers.
    Disconnected,
    /// Anything else.
    Other,
}

/// A backend error that can say which [`ErrorKind`] it is.
pub trait Error: Debug {
    /// The kind of this error, for generic handling.
    fn kind(&self) -> ErrorKind;

    /// Whether this tick's outputs reached the hardware despite the error. The engine counts
    /// the failed exchanges that did not write as "outputs lost" (the DAC keeps its last
    /// code). The default trusts a read or saturation error to have written, and nothing
    /// else; a backend whose transaction stops at the first error (Comedi's instruction
    /// list: reads first, then writes) says `false` for every error.
    fn outputs_written(&self) -> bool {
        matches!(self.kind(), ErrorKind::Read | ErrorKind::Saturated)
    }
}

impl Error for core::convert::Infallible {
    fn kind(&self) -> ErrorKind {
        match *self {}
    }
}

/// Ties a backend to its error type.
pub trait ErrorType {
    /// The backend's detailed error.
    type Error: Error;
}

/// A data-acquisition backend driven once per tick.
pub trait Daq: ErrorType {
    /// How many actuator channels this backend serves (1 to [`MAX_CHANNELS`]).
    fn channels(&self) -> usize;

    /// Samples `inputs`, then writes `outputs` (held until the next call), as one
    /// transaction. RT-safe: yes.
    fn exchange(&mut self, outputs: &Outputs, inputs: &mut Inputs) -> Result<(), Self::Error>;

    /// Puts every output into its safe state: 0 V at each piezo, relays open.
    /// RT-safe: yes.
    fn safe_state(&mut self) -> Result<(), Self::Error> {
        let mut scratch = Inputs::default();
        self.exchange(&Outputs::default(), &mut scratch)
    }

    /// The true displacement (m) and force (N) of `channel` at the last sample, where the
    /// backend knows them (the simulated plant); `None` on real hardware. RT-safe: yes.
    fn truth(&self, channel: usize) -> Option<Truth> {
        let _ = channel;
        None
    }
}

/// Ground truth of one channel, known only to a simulated backend.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Truth {
    /// Tip displacement, metres.
    pub y_m: f64,
    /// Tip force along +y, newtons: positive when the tip presses an object on its +y side
    /// (the sign of the observer's F_hat).
    pub f_n: f64,
}

impl<T: ErrorType + ?Sized> ErrorType for &mut T {
    type Error = T::Error;
}

impl<T: Daq + ?Sized> Daq for &mut T {
    fn channels(&self) -> usize {
        T::channels(self)
    }

    fn exchange(&mut self, outputs: &Outputs, inputs: &mut Inputs) -> Result<(), Self::Error> {
        T::exchange(self, outputs, inputs)
    }

    fn safe_state(&mut self) -> Result<(), Self::Error> {
        T::safe_state(self)
    }

    fn truth(&self, channel: usize) -> Option<Truth> {
        T::truth(self, channel)
    }
}
