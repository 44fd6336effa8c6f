//! The simulated bench of selfsense: a piezoelectric cantilever, its charge amplifier,
//! the HV amplifier and the DAQ, behind [`selfsense_hal::Daq`].
//! Workspace crates it depends on: `hal` only. On the RT thread when the daemon runs the `sim`
//! backend (its `exchange` is then the tick's I/O); otherwise in experiments and tests.
//!
//! The plant is the truth the observer is tested against, so it is deliberately richer
//! than the observer's model (docs/model.md section 6): a finer Prandtl-Ishlinskii
//! hysteresis, an actuator creep the observer does not model, a slightly different
//! resonance, a contact with an object that can move, a charge amplifier with leakage,
//! dielectric absorption, rails and a reset relay, an HV amplifier with gain, limit and
//! slew, and 16-bit converters with noise. It integrates its continuous-time parts
//! exactly for inputs linear over each sub-step (four per tick by default), not with the
//! observer's Tustin or ZOH filters. Every number comes from [`PlantParams`] (the
//! experiment file's `[plant]` table) and the noise from its seed: the same parameters
//! give bit-identical runs.
//!
//! # The model
//! Per channel, with U the HV amplifier's output (the voltage on the piezo):
//!
//! ```text
//! PI_true(U)  = d_p U - hysteresis_true(U)          (true Prandtl-Ishlinskii, metres)
//! y_qs_free   = PI_true(U) + creep_true(U)          (quasi-static free displacement)
//! y_free      = D_true(s) PI_true(U) + creep_true(U)
//! contact     : y_free beyond y_c  ->  y = (y_free + s_p k y_c) / (1 + s_p k),
//!               F = k (y - y_c);  else F = 0, y = y_free
//! U_eq        = y_qs_free / d_p
//! q           = (C_r - C H_true(s)) U_eq + beta F + L + Q_DA      (+ charge noise)
//! L           = (1 / R_fp) integral U dt,   Q_DA = k_DA / (1 + tau_DA s) U
//! U_o         = (C_r U - q) / C + reset offset, clipped at the rails
//! ```
//!
//! In the linear free case (no hysteresis, creep, leakage or absorption) this is
//! `U_o = H_true(s) U` and `y = d_p D_true(s) U`.
//!
//! # Timing (docs/observer-spec.md)
//! Exchange number k (k = 0 first) happens at `t_k = k Ts`. It (1) advances the plant
//! from `t_{k-1}` to `t_k` with the DAC value latched at exchange k - 1 (nothing at
//! k = 0: the plant starts at rest), (2) samples U_o at `t_k` through the ADC, (3) latches
//! the new outputs: `u_volts` (volts wanted at the piezo) are divided by the nominal HV
//! gain, quantised by the DAC, multiplied by the true HV gain and limited; the HV
//! output slews there over the following interval. The reset relay bits are latched at
//! the same time. [`SimulatedPlant::truth`] then describes the plant at `t_k`.
//!
//! # Example
//! ```
//! use selfsense_hal::{Daq, Inputs, Outputs};
//! use selfsense_plant::{PlantParams, SimulatedPlant};
//!
//! let mut plant = SimulatedPlant::new(20_000.0, &[PlantParams::default()]).unwrap();
//! let mut out = Outputs::default();
//! let mut inp = Inputs::default();
//! out.u_volts[0] = 20.0;
//! for _ in 0..2_000 {
//!     plant.exchange(&out, &mut inp).unwrap();
//! }
//! let truth = plant.channel_truth(0).unwrap();
//! // d_p U = 13.8 um less the hysteresis of the first loading (about 12 % at 20 V).
//! assert!(truth.y_m > 11.5e-6 && truth.y_m < 12.5e-6);
//! ```
#![forbid(unsafe_code)]

mod channel;
mod error;
mod lti;
mod object;
mod params;
mod rng;

pub use channel::ChannelTruth;
pub use error::{ExchangeError, PlantError};
pub use object::{ObjectParams, ObjectTruth, DROP_AFTER_S};
pub use rng::Rng;

use selfsense_hal::{Daq, ErrorType, Inputs, Outputs, Truth, MAX_CHANNELS};

use channel::Channel;
pub use lti::TfParams;
use object::Object;
pub use params::{
    BoucWenParams, ChargeAmpParams, Contact, ContactSide, CreepParams, DaqParams, FaultInjection,
    FaultWindow, HvAmpParams, HysteresisParams, MechanicsParams, NoiseBurst, PlantParams, Rail,
    RailFault,
};

/// The simulated bench: 1 to [`MAX_CHANNELS`] independent actuators behind one DAQ.
#[derive(Debug, Clone)]
pub struct SimulatedPlant {
    channels: Vec<Channel>,
    object: Option<Object>,
    ts_s: f64,
    tick: u64,
}

impl SimulatedPlant {
    /// A plant ticking at `sample_rate_hz`, one channel per parameter set, at rest.
    /// Validates every parameter set (errors name `channels[i].<key>` when there are
    /// several). RT-safe: no (allocates).
    pub fn new(sample_rate_hz: f64, channels: &[PlantParams]) -> Result<Self, PlantError> {
        if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
            return Err(PlantError::SampleRate { hz: sample_rate_hz });
        }
        if channels.is_empty() || channels.len() > MAX_CHANNELS {
            return Err(PlantError::ChannelCount {
                given: channels.len(),
            });
        }
        let ts_s = 1.0 / sample_rate_hz;
        let several = channels.len() > 1;
        let mut built = Vec::with_capacity(channels.len());
        for (i, p) in channels.iter().enumerate() {
            let mut ch = Channel::new(p, ts_s, i).map_err(|e| match e {
                PlantError::Invalid { key, reason } if several => PlantError::Invalid {
                    key: format!("channels[{i}].{key}"),
                    reason,
                },
                other => other,
            })?;
            ch.set_index(i as u8);
            built.push(ch);
        }
        Ok(Self {
            channels: built,
            object: None,
            ts_s,
            tick: 0,
        })
    }

    /// The tick period, seconds.
    pub fn period_s(&self) -> f64 {
        self.ts_s
    }

    /// The number of exchanges done so far (the next exchange is this tick).
    pub fn ticks_done(&self) -> u64 {
        self.tick
    }

    /// Everything the plant knows about `channel` at the last exchange's sample instant
    /// (at rest before the first exchange); [`Daq::truth`] gives the y and F part of it.
    /// RT-safe: yes.
    pub fn channel_truth(&self, channel: usize) -> Option<&ChannelTruth> {
        self.channels.get(channel).map(Channel::truth)
    }

    /// The parameters `channel` was built from (with the faults set since).
    pub fn params(&self, channel: usize) -> Option<&PlantParams> {
        self.channels.get(channel).map(Channel::params)
    }

    /// Puts an object at the tip of `channel` (or removes it with `None`); it acts from
    /// the next exchange's sample on. Callable between any two exchanges: an experiment
    /// moves `y_c` over time to push a force sensor against the tip. RT-safe: yes
    /// (allocates only to report an error).
    pub fn set_contact(
        &mut self,
        channel: usize,
        contact: Option<Contact>,
    ) -> Result<(), PlantError> {
        let n = self.channels.len();
        let ch = self
            .channels
            .get_mut(channel)
            .ok_or(PlantError::NoSuchChannel {
                channel,
                channels: n,
            })?;
        if let Some(c) = &contact {
            c.validate("contact")?;
        }
        ch.set_contact(contact);
        Ok(())
    }

    /// Puts an object between two fingers (or removes it with `None`), from the next
    /// exchange on: the fingers' own contacts are then the object's faces, moved with it
    /// every tick (see [`ObjectParams`]). RT-safe: yes (allocates only to report an error).
    pub fn set_object(&mut self, object: Option<ObjectParams>) -> Result<(), PlantError> {
        if let Some(o) = &object {
            o.validate("object", self.channels.len())?;
        }
        if let Some(old) = &self.object {
            for f in old.p.fingers {
                self.channels[f as usize].set_contact(None);
            }
        }
        self.object = object.map(Object::new);
        Ok(())
    }

    /// The object between the fingers at the last exchange, if there is one.
    pub fn object_truth(&self) -> Option<&ObjectTruth> {
        self.object.as_ref().map(Object::truth)
    }

    /// Replaces the fault injection of `channel` (tick windows count from the first
    /// exchange). RT-safe: yes (allocates only to report an error).
    pub fn set_faults(&mut self, channel: usize, faults: FaultInjection) -> Result<(), PlantError> {
        let n = self.channels.len();
        faults.validate("faults")?;
        self.channels
            .get_mut(channel)
            .ok_or(PlantError::NoSuchChannel {
                channel,
                channels: n,
            })?
            .set_faults(faults);
        Ok(())
    }

    /// Back to rest at t = 0 with the noise restarted from the seeds; parameters,
    /// contacts and faults are kept.
    pub fn reset(&mut self) {
        for (i, ch) in self.channels.iter_mut().enumerate() {
            ch.reset(i);
        }
        if let Some(o) = &mut self.object {
            *o = Object::new(o.p);
        }
        self.tick = 0;
    }
}

impl ErrorType for SimulatedPlant {
    type Error = ExchangeError;
}

impl Daq for SimulatedPlant {
    fn channels(&self) -> usize {
        self.channels.len()
    }

    /// Advances the plant one tick, samples, then latches `outputs` (see the crate
    /// docs for the timing). All channels are always advanced, sampled and written; the
    /// first injected fault, if any, is returned at the end. Inputs beyond
    /// [`Daq::channels`] are left as they are. RT-safe: yes.
    fn exchange(&mut self, outputs: &Outputs, inputs: &mut Inputs) -> Result<(), ExchangeError> {
        let tick = self.tick;
        // A failed write is reported before a failed read: the engine must know the outputs
        // did not all reach the piezos.
        let (mut read_error, mut write_error) = (None, None);
        if let Some(o) = &self.object {
            for (f, c) in o.p.fingers.iter().zip(o.contacts()) {
                self.channels[*f as usize].set_contact(c);
            }
        }
        for (i, ch) in self.channels.iter_mut().enumerate() {
            if tick > 0 {
                ch.advance();
            }
            match ch.sample(tick, self.ts_s) {
                Ok(v) => inputs.uo_volts[i] = v,
                Err(e) => {
                    read_error.get_or_insert(e);
                }
            }
            let relay = outputs.reset_relays & (1u8 << i) != 0;
            if let Err(e) = ch.latch(outputs.u_volts[i], relay, tick) {
                write_error.get_or_insert(e);
            }
        }
        if let Some(o) = &mut self.object {
            let mut f = [0.0; 2];
            let mut gaps = [0.0; 2];
            let mut s_p = [0.0; 2];
            for (k, idx) in o.p.fingers.iter().enumerate() {
                let ch = &self.channels[*idx as usize];
                let t = ch.truth();
                f[k] = t.f_n;
                gaps[k] = ch.contact().map_or(0.0, |c| t.y_free_m - c.y_c_m);
                s_p[k] = ch.s_p();
            }
            o.step(tick as f64 * self.ts_s, self.ts_s, f, gaps, s_p);
        }
        self.tick += 1;
        match write_error.or(read_error) {
            None => Ok(()),
            Some(e) => Err(e),
        }
    }

    /// The true y and F of `channel` at the last sample (F along +y: positive when the
    /// tip presses an object on its +y side). RT-safe: yes.
    fn truth(&self, channel: usize) -> Option<Truth> {
        self.channels.get(channel).map(|c| Truth {
            y_m: c.truth().y_m,
            f_n: c.truth().f_n,
        })
    }
}
