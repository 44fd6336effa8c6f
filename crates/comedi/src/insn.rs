//! The instruction list of one tick, prepared at open.
//!
//! Layout, for `n` actuator channels of which `m` have a reset relay:
//!
//! | index             | insn         | subdevice / chanspec         | data                 |
//! |-------------------|--------------|------------------------------|----------------------|
//! | `0 .. n`          | `INSN_READ`  | AI of channel i              | the sampled code     |
//! | `n .. 2n`         | `INSN_WRITE` | AO of channel i              | the code to write    |
//! | `2n .. 2n + m`    | `INSN_WRITE` | DO line of each relay        | 0 or 1               |
//!
//! Reads come first, so one `comedi_do_insnlist` samples every input and then writes every
//! output (the HAL's "sample, then write" transaction). Each instruction has `n = 1` and its
//! own data word. The data words live in one heap buffer that is only ever reached through a
//! raw pointer (the kernel writes into it), so the list can move with its owner.

use selfsense_comedi_sys as sys;

/// One instruction of a plan, before it is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slot {
    /// `INSN_READ` or `INSN_WRITE`.
    pub insn: u32,
    /// Subdevice index.
    pub subdevice: u32,
    /// Packed channel, range and aref (`CR_PACK`).
    pub chanspec: u32,
}

impl Slot {
    /// An `INSN_READ` of one sample.
    pub const fn read(subdevice: u32, channel: u32, range: u32, aref: u32) -> Self {
        Self {
            insn: sys::INSN_READ,
            subdevice,
            chanspec: sys::cr_pack(channel, range, aref),
        }
    }

    /// An `INSN_WRITE` of one sample.
    pub const fn write(subdevice: u32, channel: u32, range: u32, aref: u32) -> Self {
        Self {
            insn: sys::INSN_WRITE,
            subdevice,
            chanspec: sys::cr_pack(channel, range, aref),
        }
    }
}

/// A `comedi_insnlist` with its instructions and data words, ready for
/// `comedi_do_insnlist`.
pub struct InsnPlan {
    insns: Box<[sys::comedi_insn]>,
    /// `Box<[lsampl_t]>` of `insns.len()` words, owned through this pointer (see `Drop`).
    data: *mut sys::lsampl_t,
    n_reads: usize,
}

// SAFETY: the plan owns both buffers; the raw pointers point only into them and are never
// shared outside the plan, so moving the plan to another thread moves sole ownership.
unsafe impl Send for InsnPlan {}

impl InsnPlan {
    /// Lays out `reads` followed by `writes`, one data word each, all words 0.
    pub fn new(reads: &[Slot], writes: &[Slot]) -> Self {
        let len = reads.len() + writes.len();
        let data: Box<[sys::lsampl_t]> = vec![0; len].into_boxed_slice();
        let data = Box::into_raw(data).cast::<sys::lsampl_t>();
        let insns = reads
            .iter()
            .chain(writes)
            .enumerate()
            .map(|(i, s)| sys::comedi_insn {
                insn: s.insn,
                n: 1,
                // SAFETY: i < len, the length of the allocation `data` points to.
                data: unsafe { data.add(i) },
                subdev: s.subdevice,
                chanspec: s.chanspec,
                unused: [0; 3],
            })
            .collect();
        Self {
            insns,
            data,
            n_reads: reads.len(),
        }
    }

    /// Number of instructions.
    pub fn len(&self) -> usize {
        self.insns.len()
    }

    /// Whether the plan has no instruction.
    pub fn is_empty(&self) -> bool {
        self.insns.is_empty()
    }

    /// Number of leading `INSN_READ`s.
    pub fn n_reads(&self) -> usize {
        self.n_reads
    }

    /// The laid-out instructions.
    pub fn insns(&self) -> &[sys::comedi_insn] {
        &self.insns
    }

    /// The data word of instruction `i` (what the last call read, or what the next writes).
    /// Panics if `i >= len()`.
    #[inline]
    pub fn word(&self, i: usize) -> u32 {
        assert!(i < self.insns.len());
        // SAFETY: in bounds (checked), the buffer is initialised, and no reference to it
        // exists (it is only reached through this raw pointer).
        unsafe { self.data.add(i).read() }
    }

    /// Sets the data word of instruction `i`. Panics if `i >= len()`.
    #[inline]
    pub fn set_word(&mut self, i: usize, value: u32) {
        assert!(i < self.insns.len());
        // SAFETY: as in `word`; `&mut self` excludes a concurrent call.
        unsafe { self.data.add(i).write(value) }
    }

    /// The `comedi_insnlist` to hand to `comedi_do_insnlist`. It borrows `self` mutably:
    /// the kernel writes the read words through it.
    pub fn as_insnlist(&mut self) -> sys::comedi_insnlist {
        sys::comedi_insnlist {
            // At most 2 * MAX_CHANNELS + MAX_CHANNELS instructions.
            n_insns: self.insns.len() as u32,
            insns: self.insns.as_mut_ptr(),
        }
    }
}

impl Drop for InsnPlan {
    fn drop(&mut self) {
        let len = self.insns.len();
        // SAFETY: `data` came from `Box::into_raw` of a boxed slice of `len` words in `new`
        // and is released only here.
        drop(unsafe { Box::from_raw(core::ptr::slice_from_raw_parts_mut(self.data, len)) });
    }
}

impl core::fmt::Debug for InsnPlan {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("InsnPlan")
            .field("n_reads", &self.n_reads)
            .field("insns", &self.insns)
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sys::{cr_aref, cr_chan, cr_range};

    #[test]
    fn reads_come_first_then_writes_one_word_each() {
        let reads = [Slot::read(0, 3, 1, sys::AREF_DIFF), Slot::read(0, 5, 0, 0)];
        let writes = [
            Slot::write(1, 2, 0, 0),
            Slot::write(1, 4, 1, 0),
            Slot::write(2, 7, 0, 0),
        ];
        let mut plan = InsnPlan::new(&reads, &writes);
        assert_eq!(plan.len(), 5);
        assert_eq!(plan.n_reads(), 2);
        let kinds: Vec<u32> = plan.insns().iter().map(|i| i.insn).collect();
        assert_eq!(
            kinds,
            [
                sys::INSN_READ,
                sys::INSN_READ,
                sys::INSN_WRITE,
                sys::INSN_WRITE,
                sys::INSN_WRITE
            ]
        );
        let decoded: Vec<(u32, u32, u32, u32)> = plan
            .insns()
            .iter()
            .map(|i| {
                (
                    i.subdev,
                    cr_chan(i.chanspec),
                    cr_range(i.chanspec),
                    cr_aref(i.chanspec),
                )
            })
            .collect();
        assert_eq!(
            decoded,
            [
                (0, 3, 1, 2),
                (0, 5, 0, 0),
                (1, 2, 0, 0),
                (1, 4, 1, 0),
                (2, 7, 0, 0)
            ]
        );
        for insn in plan.insns() {
            assert_eq!(insn.n, 1);
            assert_eq!(insn.unused, [0; 3]);
        }
        // Each instruction has its own word, consecutive in one buffer.
        let base = plan.insns()[0].data;
        for (i, insn) in plan.insns().iter().enumerate() {
            assert_eq!(insn.data, base.wrapping_add(i));
        }
        // Words written through the API are what the kernel would see, and vice versa.
        plan.set_word(3, 12345);
        // SAFETY: test-only read of the word the kernel would write to/read from.
        assert_eq!(unsafe { plan.insns()[3].data.read() }, 12345);
        // SAFETY: as above, standing in for the kernel's copy_to_user.
        unsafe { plan.insns()[0].data.write(777) };
        assert_eq!(plan.word(0), 777);
        let list = plan.as_insnlist();
        assert_eq!(list.n_insns, 5);
        assert_eq!(list.insns.cast_const(), plan.insns().as_ptr());
    }

    #[test]
    fn a_moved_plan_keeps_valid_pointers() {
        let plan = InsnPlan::new(&[Slot::read(0, 0, 0, 0)], &[Slot::write(1, 0, 0, 0)]);
        let before = plan.insns()[1].data;
        let mut moved = Box::new(plan);
        moved.set_word(1, 9);
        assert_eq!(moved.insns()[1].data, before);
        assert_eq!(moved.word(1), 9);
    }
}
