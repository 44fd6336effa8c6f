//! The pure part of a tick and of the safe state: laying out the two instruction lists,
//! filling the output words, reading the input words. The device module adds only the
//! `comedi_do_insnlist` call between them, so these functions are tested without a card.

// Without the `hardware` feature only the tests use this module.
#![cfg_attr(not(feature = "hardware"), allow(dead_code))]

use selfsense_hal::{Inputs, Outputs};

use crate::convert::ChannelScaling;
use crate::insn::{InsnPlan, Slot};

/// A charge-amplifier reset relay on a digital line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Relay {
    /// The line's `INSN_WRITE`.
    pub slot: Slot,
    /// Actuator channel: bit of [`Outputs::reset_relays`].
    pub channel: u8,
    /// The relay closes on a low line.
    pub active_low: bool,
}

impl Relay {
    /// The word to write for `reset_relays`.
    #[inline]
    pub fn word(&self, reset_relays: u8) -> u32 {
        let closed = (reset_relays >> self.channel) & 1 == 1;
        u32::from(closed != self.active_low)
    }
}

/// The tick's list (AI reads, then AO writes, then relay writes) and the safe state's
/// (the same writes only, words preset to 0 V and relays open).
pub(crate) fn build_plans(
    ai: &[Slot],
    ao: &[Slot],
    relays: &[Relay],
    scaling: &[ChannelScaling],
) -> (InsnPlan, InsnPlan) {
    let writes: Vec<Slot> = ao
        .iter()
        .copied()
        .chain(relays.iter().map(|r| r.slot))
        .collect();
    let plan = InsnPlan::new(ai, &writes);
    let mut safe = InsnPlan::new(&[], &writes);
    for (i, s) in scaling.iter().enumerate() {
        safe.set_word(i, s.zero_code);
    }
    for (k, r) in relays.iter().enumerate() {
        safe.set_word(ao.len() + k, r.word(0));
    }
    (plan, safe)
}

/// Writes the AO and relay words of `plan` for `outputs`. RT-safe: yes.
#[inline]
pub(crate) fn fill_outputs(
    plan: &mut InsnPlan,
    scaling: &[ChannelScaling],
    relays: &[Relay],
    outputs: &Outputs,
) {
    let n = scaling.len();
    for (i, s) in scaling.iter().enumerate() {
        plan.set_word(n + i, s.ao_code(outputs.u_volts[i]));
    }
    for (k, r) in relays.iter().enumerate() {
        plan.set_word(2 * n + k, r.word(outputs.reset_relays));
    }
}

/// Converts the AI words of `plan` into `inputs`; returns the mask of channels whose code
/// is at a converter rail. RT-safe: yes.
#[inline]
pub(crate) fn read_inputs(plan: &InsnPlan, scaling: &[ChannelScaling], inputs: &mut Inputs) -> u8 {
    let mut saturated = 0u8;
    for (i, s) in scaling.iter().enumerate() {
        let code = plan.word(i);
        inputs.uo_volts[i] = s.uo_volts(code);
        saturated |= u8::from(s.ai_saturated(code)) << i;
    }
    saturated
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::convert::{Conversion, LinearRange};
    use selfsense_comedi_sys as sys;

    fn scaling(gain: f64, sign: f64, offset: f64) -> ChannelScaling {
        let r = LinearRange {
            min: -10.0,
            max: 10.0,
            maxdata: 65535,
        };
        let c = (Conversion::Linear(r), 65535);
        ChannelScaling::new(c, c, gain, sign, offset, 150.0)
    }

    fn layout() -> (Vec<ChannelScaling>, Vec<Slot>, Vec<Slot>, Vec<Relay>) {
        let scaling = vec![scaling(20.0, 1.0, 0.0), scaling(-20.0, -1.0, 0.5)];
        let ai = vec![Slot::read(0, 0, 0, 0), Slot::read(0, 1, 1, sys::AREF_DIFF)];
        let ao = vec![Slot::write(1, 0, 0, 0), Slot::write(1, 1, 0, 0)];
        let relays = vec![Relay {
            slot: Slot::write(2, 5, 0, 0),
            channel: 1,
            active_low: true,
        }];
        (scaling, ai, ao, relays)
    }

    #[test]
    fn tick_list_is_reads_then_ao_then_relays() {
        let (scaling, ai, ao, relays) = layout();
        let (plan, safe) = build_plans(&ai, &ao, &relays, &scaling);
        let got: Vec<(u32, u32, u32)> = plan
            .insns()
            .iter()
            .map(|i| (i.insn, i.subdev, sys::cr_chan(i.chanspec)))
            .collect();
        assert_eq!(
            got,
            [
                (sys::INSN_READ, 0, 0),
                (sys::INSN_READ, 0, 1),
                (sys::INSN_WRITE, 1, 0),
                (sys::INSN_WRITE, 1, 1),
                (sys::INSN_WRITE, 2, 5),
            ]
        );
        assert_eq!(sys::cr_range(plan.insns()[1].chanspec), 1);
        assert_eq!(sys::cr_aref(plan.insns()[1].chanspec), sys::AREF_DIFF);
        // The safe list is the writes only, preset to 0 V (mid-scale) and the relay open
        // (an active-low relay is open with the line high).
        let safe_got: Vec<(u32, u32, u32)> = safe
            .insns()
            .iter()
            .map(|i| (i.insn, i.subdev, sys::cr_chan(i.chanspec)))
            .collect();
        assert_eq!(safe_got, got[2..]);
        assert_eq!(
            (0..3).map(|i| safe.word(i)).collect::<Vec<_>>(),
            [32768, 32768, 1]
        );
    }

    #[test]
    fn outputs_fill_the_write_words() {
        let (scaling, ai, ao, relays) = layout();
        let (mut plan, _) = build_plans(&ai, &ao, &relays, &scaling);
        let mut out = Outputs::default();
        out.u_volts[0] = 100.0; // 5 V at the card: 15/20 * 65535 = 49151.25
        out.u_volts[1] = 100.0; // gain -20: -5 V: 5/20 * 65535 = 16383.75
        out.reset_relays = 0b10; // channel 1's relay closed: active low, line 0
        fill_outputs(&mut plan, &scaling, &relays, &out);
        assert_eq!(
            [plan.word(2), plan.word(3), plan.word(4)],
            [49151, 16384, 0]
        );
        out.reset_relays = 0b01; // only channel 0 (which has no relay)
        fill_outputs(&mut plan, &scaling, &relays, &out);
        assert_eq!(plan.word(4), 1);
        // The read words are not touched by filling the outputs.
        assert_eq!([plan.word(0), plan.word(1)], [0, 0]);
    }

    #[test]
    fn input_words_become_uo_volts() {
        let (scaling, ai, ao, relays) = layout();
        let (mut plan, _) = build_plans(&ai, &ao, &relays, &scaling);
        // What the kernel would have written: code 0 (rail) and 49151.
        plan.set_word(0, 0);
        plan.set_word(1, 49151);
        let mut inputs = Inputs::default();
        let sat = read_inputs(&plan, &scaling, &mut inputs);
        assert_eq!(inputs.uo_volts[0], -10.0);
        let v = 49151.0 / 65535.0 * 20.0 - 10.0;
        assert!((inputs.uo_volts[1] - -(v - 0.5)).abs() < 1e-12);
        assert_eq!(sat, 0b01);
    }
}
