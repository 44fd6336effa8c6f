//! The commands the loop takes ([`Command`]), prepared off the real-time thread, and how the
//! engine applies them between ticks ([`Engine::apply`]): mode switches (bumpless),
//! references, resets, faults and their clearing, the contact mode, the calibration.

use selfsense_hal::Daq;
use selfsense_observer::ContactMode;
use selfsense_telemetry::Mode;

use crate::{Channel, Engine, FaultReason, Garbage, GraspSpec, LeaveControl, Waveform};

/// A command to the loop, prepared off the real-time thread. `channel: None` means all.
#[derive(Debug)]
pub enum Command {
    /// Switch mode (bumpless).
    SetMode {
        /// Channel.
        channel: Option<u8>,
        /// The new mode (not [`Mode::Fault`]: use [`Command::Fault`]).
        mode: Mode,
    },
    /// A new displacement reference (metres), starting now. Range-checked by the sender.
    SetReference {
        /// Channel.
        channel: u8,
        /// The waveform, its time origin at the tick the command is applied.
        wave: Box<Waveform>,
    },
    /// A new force reference (newtons) for force mode, starting now. Range-checked by the
    /// sender ([`Waveform::check_force`]).
    SetForceReference {
        /// Channel.
        channel: u8,
        /// The waveform, its time origin at the tick the command is applied.
        wave: Box<Waveform>,
    },
    /// A new open-loop voltage (volts) for observe mode, starting now.
    SetVoltage {
        /// Channel.
        channel: u8,
        /// The waveform, its time origin at the tick the command is applied.
        wave: Box<Waveform>,
    },
    /// Close the charge-amplifier reset relay for the configured time.
    ResetChargeAmp {
        /// Channel.
        channel: Option<u8>,
    },
    /// Declare contact, free motion, or let the observer detect it.
    SetContactMode {
        /// Channel.
        channel: Option<u8>,
        /// The mode.
        mode: ContactMode,
    },
    /// Turn the free-motion self-calibration's learning on or off, or forget what it
    /// learnt (channels without one ignore it).
    Calibration {
        /// Channel.
        channel: Option<u8>,
        /// What to do.
        action: CalibrationControl,
    },
    /// Grasp: the fingers close in displacement control, each switches to force control at
    /// its touch, and together they hold the force (see the grasp module's table). Fingers
    /// without a force loop are left out. Range-checked by the sender.
    Grasp(GraspSpec),
    /// Open the fingers of a grasp back to where they started.
    Release {
        /// The fingers: bit i for channel i.
        fingers: u32,
    },
    /// Enter the fault state: every output ramps to 0 V and stays there.
    Fault,
    /// Leave the fault state (to off).
    ClearFault,
}

/// What [`Command::Calibration`] does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibrationControl {
    /// Learn (in the free motion the calibration is configured to learn in).
    Enable,
    /// Stop learning; the corrections stay.
    Disable,
    /// Corrections to 0, uncertainty to the prior.
    Reset,
}

impl Channel {
    /// Switches this channel's mode, bumplessly (RT-safe: yes): entering control presets
    /// the controller to the present voltage and, without a new reference, holds the
    /// present estimate; entering force control does the same with the present F_hat;
    /// leaving a closed loop forgets its reference and holds the voltage (or ramps it to 0 V,
    /// by `leave`). A fault is left only by [`Command::ClearFault`]; force mode needs a force
    /// loop.
    pub(crate) fn switch_mode(&mut self, mode: Mode, leave: LeaveControl) {
        let c = self;
        if c.mode == Mode::Fault
            || c.mode == mode
            || mode == Mode::Fault
            || (mode == Mode::Force && c.force.is_none())
        {
            return;
        }
        // Leaving a closed loop forgets its reference: the next entry holds.
        if c.mode == Mode::Control {
            c.ref_explicit = false;
        }
        if let (Mode::Force, Some(f)) = (c.mode, c.force.as_mut()) {
            f.explicit = false;
        }
        match mode {
            Mode::Control => {
                c.controller.bumpless_start(c.u_now_v);
                if !c.ref_explicit {
                    c.ref_hold = Some(c.last_y_hat_m);
                }
            }
            Mode::Force => {
                if let Some(f) = c.force.as_mut() {
                    f.controller.bumpless_start(c.u_now_v);
                    if !f.explicit {
                        f.hold = Some(c.last_f_hat_n);
                    }
                }
            }
            Mode::Observe => {
                let hold = match (c.mode, leave) {
                    (Mode::Control | Mode::Force, LeaveControl::RampToZero) => 0.0,
                    _ => c.u_now_v,
                };
                c.volt_hold = Some(hold);
            }
            Mode::Off | Mode::Fault => {}
        }
        c.force_limited = false;
        c.guard_restart = true;
        c.mode = mode;
        c.mode_changed = true;
    }
}

impl<D: Daq> Engine<D> {
    pub(crate) fn each(&mut self, channel: Option<u8>) -> core::ops::Range<usize> {
        match channel {
            Some(c) if (c as usize) < self.channels.len() => c as usize..c as usize + 1,
            Some(_) => 0..0,
            None => 0..self.channels.len(),
        }
    }

    /// Applies a command before the next tick. Returns the replaced waveform (if any), which
    /// the caller must drop off the real-time thread. RT-safe: yes.
    pub fn apply(&mut self, cmd: Command) -> Option<Garbage> {
        let t = self.tick as f64 * self.ts_s;
        let leave = self.leave_control;
        match cmd {
            Command::SetMode { channel, mode } => {
                for i in self.each(channel) {
                    let c = &mut self.channels[i];
                    c.grasp.cancel();
                    c.switch_mode(mode, leave);
                }
                None
            }
            Command::SetReference { channel, wave } => {
                let c = match self.channels.get_mut(channel as usize) {
                    Some(c) => c,
                    None => return Some(wave),
                };
                c.grasp.cancel();
                c.ref_origin_s = t;
                c.ref_hold = None;
                c.ref_explicit = true;
                Some(core::mem::replace(&mut c.reference, wave))
            }
            Command::SetForceReference { channel, wave } => {
                let Some(c) = self.channels.get_mut(channel as usize) else {
                    return Some(wave);
                };
                let Some(f) = c.force.as_mut() else {
                    return Some(wave);
                };
                f.origin_s = t;
                f.hold = None;
                f.explicit = true;
                c.grasp.cancel();
                Some(core::mem::replace(&mut f.reference, wave))
            }
            Command::SetVoltage { channel, wave } => {
                let c = match self.channels.get_mut(channel as usize) {
                    Some(c) => c,
                    None => return Some(wave),
                };
                c.volt_origin_s = t;
                c.volt_hold = None;
                Some(core::mem::replace(&mut c.voltage, wave))
            }
            Command::ResetChargeAmp { channel } => {
                let n = self.reset_ticks;
                for i in self.each(channel) {
                    self.channels[i].reset_ticks_left = n;
                }
                None
            }
            Command::SetContactMode { channel, mode } => {
                for i in self.each(channel) {
                    self.channels[i].observer.set_contact_mode(mode);
                }
                None
            }
            Command::Calibration { channel, action } => {
                for i in self.each(channel) {
                    if let Some(cal) = self.channels[i].observer.calibration_mut() {
                        match action {
                            CalibrationControl::Enable => cal.set_enabled(true),
                            CalibrationControl::Disable => cal.set_enabled(false),
                            CalibrationControl::Reset => cal.reset(),
                        }
                    }
                }
                None
            }
            Command::Grasp(spec) => {
                let ts = self.ts_s;
                let mut fingers = 0;
                for (i, c) in self.channels.iter_mut().enumerate() {
                    if spec.fingers & (1 << i) != 0 && c.force.is_some() && c.mode != Mode::Fault {
                        fingers |= 1 << i;
                    }
                }
                for (i, c) in self.channels.iter_mut().enumerate() {
                    if fingers & (1 << i) != 0 {
                        let from = (c.last_y_hat_m, c.last_f_hat_n, c.u_now_v, c.mode);
                        let d_p = c.d_p_m_per_v;
                        c.grasp.start(GraspSpec { fingers, ..spec }, from, d_p, ts);
                    }
                }
                None
            }
            Command::Release { fingers } => {
                for (i, c) in self.channels.iter_mut().enumerate() {
                    if fingers & (1 << i) != 0 {
                        c.grasp.release();
                    }
                }
                None
            }
            Command::Fault => {
                self.fault_all(FaultReason::Commanded);
                None
            }
            Command::ClearFault => {
                self.fault_reason = None;
                let n = self.reset_ticks;
                for c in &mut self.channels {
                    if c.mode == Mode::Fault {
                        c.mode = Mode::Off;
                        c.mode_changed = true;
                        c.stage.resume();
                        c.controller.reset();
                        if let Some(f) = c.force.as_mut() {
                            f.controller.reset();
                        }
                        if !c.observer.is_finite() {
                            // A non-finite state stays non-finite: start the observer
                            // afresh and re-baseline it on a charge-amplifier reset.
                            c.observer.reset();
                            c.last_y_hat_m = 0.0;
                            c.reset_ticks_left = n;
                        }
                    }
                }
                None
            }
        }
    }

    pub(crate) fn fault_all(&mut self, reason: FaultReason) {
        self.fault_reason.get_or_insert(reason);
        for c in &mut self.channels {
            if c.mode != Mode::Fault {
                c.mode = Mode::Fault;
                c.mode_changed = true;
            }
            // A reference given before the fault is never followed after it: the next
            // entry into a closed loop holds (bumpless); a grasp stops.
            c.ref_explicit = false;
            c.grasp.cancel();
            if let Some(f) = c.force.as_mut() {
                f.explicit = false;
            }
        }
    }
}
