//! One tick of the engine ([`Engine::tick`]): the exchange, then per channel the observer,
//! the checks that fault, the mode's voltage, the output stage and the frame.

use selfsense_hal::{Daq, Error as _, MAX_CHANNELS};
use selfsense_observer::FrameIo;
use selfsense_telemetry::{events, Frame, Mode};

use crate::{Engine, FaultReason, GuardSample};

impl<D: Daq> Engine<D> {
    /// One tick. Returns one frame per channel. RT-safe: yes.
    pub fn tick(&mut self) -> &[Frame] {
        let t_s = self.tick as f64 * self.ts_s;
        let mut io_events = 0;
        for (i, c) in self.channels.iter().enumerate() {
            self.outputs.u_volts[i] = c.u_now_v;
        }
        let previous = self.inputs;
        let io_error_before = self.io_error_before;
        if let Err(e) = self.daq.exchange(&self.outputs, &mut self.inputs) {
            let kind = e.kind();
            io_events = match kind {
                selfsense_hal::ErrorKind::Write => events::IO_WRITE_ERROR,
                _ => events::IO_READ_ERROR,
            };
            // Outputs not written (a write error, a device gone, or a backend whose failed
            // read stops the transaction): these count towards `output_lost`.
            let write = !e.outputs_written();
            self.inputs = previous;
            self.io_errors_in_a_row = self.io_errors_in_a_row.saturating_add(1);
            self.write_errors_in_a_row = if write {
                self.write_errors_in_a_row.saturating_add(1)
            } else {
                0
            };
            self.io_error_before = true;
            if self.io_errors_in_a_row > self.io_error_limit {
                self.fault_all(match kind {
                    selfsense_hal::ErrorKind::Read | selfsense_hal::ErrorKind::Saturated => {
                        FaultReason::ReadErrors
                    }
                    _ => FaultReason::WriteErrors,
                });
            }
        } else {
            self.io_errors_in_a_row = 0;
            self.write_errors_in_a_row = 0;
            self.io_error_before = false;
            self.confirmed_v = self.outputs.u_volts;
        }
        let mut relays = 0_u8;
        let mut any_fault: Option<FaultReason> = None;
        // The grasp groups as of the last tick: who has touched, who found nothing.
        let (mut touched, mut no_object, mut held) = (0_u32, 0_u32, 0_u32);
        // How far each held finger went on since held (the centring's common part), m; and
        // its voltage model's free displacement now and when held, m (the grip check).
        let mut held_moved_m = [0.0_f64; MAX_CHANNELS];
        let mut held_grip_m = [(0.0_f64, 0.0_f64); MAX_CHANNELS];
        for (i, c) in self.channels.iter().enumerate() {
            if c.grasp.touched() {
                touched |= 1 << i;
            }
            if let Some(d) = c.grasp.moved_since_held_m(c.last_y_hat_m) {
                held |= 1 << i;
                held_moved_m[i] = d;
                held_grip_m[i] = c.grasp.grip_since_held_m(c.last_y_u_m);
            }
            if matches!(c.grasp.phase, crate::GraspPhase::NoObject { .. }) {
                no_object |= 1 << i;
            }
        }
        for (i, c) in self.channels.iter_mut().enumerate() {
            let uo = self.inputs.uo_volts[i];
            let resetting = c.reset_ticks_left > 0;
            // A sample beyond the automatic-reset threshold is not trusted either: it may be
            // a rail the ADC reads one code short of (`|U_o| >= rail` misses it), and the
            // reset that follows would re-baseline the observer on it.
            let auto_reset = !resetting
                && (self
                    .auto_reset_fraction
                    .is_some_and(|f| uo.abs() > f * c.rail_v)
                    || self
                        .auto_reset_interval_ticks
                        .is_some_and(|n| c.since_reset_ticks >= n));
            c.since_reset_ticks = if resetting || auto_reset {
                0
            } else {
                c.since_reset_ticks.saturating_add(1)
            };
            let est = c
                .observer
                .step(c.u_held_v, uo, resetting || auto_reset || io_events != 0);
            // The voltage model's free displacement: what the guard and the grip check
            // compare the estimate with (it does not depend on U_o).
            let y_u = {
                let s = c.observer.last_static();
                (s.q_hys_c + s.q_cr_c - s.q_da_c) * c.inv_alpha
            };
            if auto_reset {
                c.reset_ticks_left = self.reset_ticks;
            }
            let group = c.grasp.group();
            if group & no_object & !(1 << i) != 0
                && !matches!(c.grasp.phase, crate::GraspPhase::NoObject { .. })
            {
                // Another finger found no object: this one opens too.
                c.grasp.release();
            }
            // The centring acts on how far this finger went on since held beyond the mean of
            // the group's held fingers (as of the last tick, for all alike): a common move
            // (the grip compressing, the estimates drifting together) is no drift of the
            // object, and the offsets of the group sum to zero.
            // The grip check: the group's held fingers' free displacements by the voltage
            // model (not the estimate), summed, against their sum when held. Holding a force
            // on a passive object, the grip closes (the object creeps) or stays; it opens
            // only if the force estimate drifts and the true force goes (a translation of
            // the object moves the fingers alike and leaves the sum).
            let (mut sum_m, mut n) = (0.0, 0_u32);
            let (mut grip_m, mut grip_abs_m) = (0.0, 0.0);
            for j in 0..MAX_CHANNELS {
                if (group & held) & (1 << j) != 0 {
                    sum_m += held_moved_m[j];
                    n += 1;
                    grip_m += held_grip_m[j].0;
                    grip_abs_m += held_grip_m[j].1;
                }
            }
            let held_here = held & (1 << i) != 0;
            let centring_m = if held_here {
                held_moved_m[i] - sum_m / f64::from(n.max(1))
            } else {
                0.0
            };
            let grip_opened = held_here
                && c.guard
                    .as_ref()
                    .is_some_and(|g| grip_m < -g.grip_bound_m(grip_abs_m));
            c.grasp_step(
                (est.f_hat_n, est.y_hat_m, y_u),
                group != 0 && group & touched == group,
                est.bridging,
                centring_m,
                grip_opened,
            );
            let mut ev = io_events | c.grasp.phase.events();
            let mut y_ref = f64::NAN;
            let mut f_ref = f64::NAN;
            let wanted = match c.mode {
                Mode::Control | Mode::Force => {
                    let error = match (c.mode, c.force.as_mut()) {
                        (Mode::Force, Some(fl)) => {
                            f_ref = match fl.hold {
                                Some(v) => v,
                                None => fl.reference.eval(t_s - fl.origin_s),
                            };
                            f_ref - est.f_hat_n
                        }
                        _ => {
                            y_ref = match c.ref_hold {
                                Some(v) => v,
                                None => c.reference.eval(t_s - c.ref_origin_s),
                            };
                            y_ref - est.y_hat_m
                        }
                    };
                    let f = est.f_hat_n;
                    let limit = self.force_limit.filter(|(fl, _)| {
                        let threshold = if c.force_limited {
                            fl.max_abs_n * fl.release_fraction
                        } else {
                            fl.max_abs_n
                        };
                        f.abs() > threshold
                    });
                    c.force_limited = limit.is_some();
                    if let Some(g) = c.guard.as_mut() {
                        if c.guard_restart {
                            g.restart(c.u_held_v, y_u, est.y_hat_m, f);
                            c.guard_restart = false;
                        } else if let Some(cause) = g.step(&GuardSample {
                            u_v: c.u_held_v,
                            y_u_m: y_u,
                            y_hat_m: est.y_hat_m,
                            f_hat_n: f,
                            contact: est.contact_weight > 0.0,
                            force_control: c.mode == Mode::Force,
                            at_limit: c.u_held_v <= c.limits.u_min_v
                                || c.u_held_v >= c.limits.u_max_v,
                        }) {
                            ev |= events::RUNAWAY_GUARD;
                            any_fault.get_or_insert(FaultReason::Runaway {
                                channel: i as u8,
                                cause,
                            });
                        }
                    }
                    let controller = match (c.mode, c.force.as_mut()) {
                        (Mode::Force, Some(fl)) => &mut fl.controller,
                        _ => &mut c.controller,
                    };
                    match limit {
                        Some((_, back_off_step_v)) => {
                            ev |= events::FORCE_LIMIT;
                            // Away from the force: a positive F_hat (the tip pressing along
                            // +y) is relieved by a lower voltage. The loop may go further
                            // away (to a reference that needs less force), never towards it:
                            // a limit that only held would keep the tip pressed, the loop
                            // unable to retreat, for as long as the force stays above the
                            // release threshold.
                            let away = c.stage.last_v() - back_off_step_v.copysign(f);
                            let v = controller.step(error, c.stage.last_v(), &c.limits);
                            if (v - away) * f.signum() < 0.0 {
                                v
                            } else {
                                controller.bumpless_start(away);
                                away
                            }
                        }
                        // The force loop holds its voltage while the observer bridges a
                        // reset: F_hat is then a prediction, not a measurement.
                        None if c.mode == Mode::Force && est.bridging => {
                            let v = c.stage.last_v();
                            controller.bumpless_start(v);
                            v
                        }
                        None => controller.step(error, c.stage.last_v(), &c.limits),
                    }
                }
                Mode::Observe => match c.volt_hold {
                    Some(v) => v,
                    None => c.voltage.eval(t_s - c.volt_origin_s),
                },
                Mode::Off | Mode::Fault => {
                    ev |= events::RAMPING_DOWN;
                    let last = c.stage.last_v();
                    last - last.clamp(-c.ramp_step_v, c.ramp_step_v)
                }
            };
            let next = c.stage.apply(wanted);
            let oe = c.stage.events();
            c.stage.clear_events();
            if oe.clamped {
                ev |= events::CLAMPED;
            }
            if oe.slew_limited {
                ev |= events::SLEW_LIMITED;
            }
            if oe.non_finite_input || !est.y_hat_m.is_finite() || !est.f_hat_n.is_finite() {
                ev |= events::NON_FINITE;
                any_fault.get_or_insert(FaultReason::NonFinite { channel: i as u8 });
            }
            // A sample after a failed exchange may show the voltage of the tick before (the
            // DAC kept its code): not trusted by the stuck check either.
            let trusted = !est.bridging && io_events == 0 && !io_error_before;
            if let Some(s) = c.stuck.as_mut() {
                if s.step(c.u_held_v, uo, trusted) {
                    ev |= events::UO_STUCK;
                    any_fault.get_or_insert(FaultReason::UoStuck { channel: i as u8 });
                }
            }
            if est.bridging {
                c.bridged_in_a_row = c.bridged_in_a_row.saturating_add(1);
            } else {
                c.bridged_in_a_row = 0;
            }
            if let Some(max) = c.max_bridging_ticks {
                // Every tick past the limit out of fault (again after a clear: the count
                // runs on while the bridging does).
                if c.bridged_in_a_row > max && c.mode != Mode::Fault {
                    ev |= events::BRIDGING_TIMEOUT;
                    any_fault.get_or_insert(FaultReason::BridgingTimeout { channel: i as u8 });
                }
            }
            if auto_reset {
                ev |= events::AUTO_RESET;
            }
            if resetting {
                ev |= events::RESET_RELAY;
                relays |= 1 << i;
                c.reset_ticks_left -= 1;
            }
            if c.mode_changed {
                ev |= events::MODE_CHANGE;
                c.mode_changed = false;
            }
            let truth = self.daq.truth(i);
            self.frames[i] = est.frame(FrameIo {
                tick: self.tick,
                t_s,
                channel: i as u8,
                mode: c.mode,
                y_ref_m: y_ref,
                f_ref_n: f_ref,
                u_v: c.u_held_v,
                uo_v: uo,
                y_true_m: truth.map_or(f64::NAN, |t| t.y_m),
                f_true_n: truth.map_or(f64::NAN, |t| t.f_n),
                events: ev,
            });
            if est.y_hat_m.is_finite() {
                c.last_y_hat_m = est.y_hat_m;
            }
            if est.f_hat_n.is_finite() {
                c.last_f_hat_n = est.f_hat_n;
            }
            if y_u.is_finite() {
                c.last_y_u_m = y_u;
            }
            c.u_held_v = c.u_now_v;
            c.u_now_v = next;
        }
        if let Some(reason) = any_fault {
            // NaN or infinity anywhere, a stuck U_o, bridging for too long: the safe state,
            // latched.
            self.fault_all(reason);
        }
        self.outputs.reset_relays = relays;
        self.tick += 1;
        &self.frames[..self.channels.len()]
    }
}
