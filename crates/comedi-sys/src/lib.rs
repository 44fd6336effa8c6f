//! Raw bindings to comedilib, the user-space library of the Linux Comedi DAQ drivers.
//! No workspace dependencies; `selfsense-comedi` is its one user. Not RT code of its own, but
//! the `comedi_do_insnlist` call of `selfsense-comedi`'s tick goes through it on the RT thread.
//!
//! # How the bindings are made
//! Everything below is the output of bindgen run on Debian's `comedilib.h` (package
//! `libcomedi-dev`) by `scripts/gen-comedi-bindings.sh`, **committed** to the repository:
//! building this crate needs neither libclang nor the comedilib headers. The script
//! allow-lists the `comedi_*` functions, the structs they take (`comedi_insn`,
//! `comedi_insnlist`, `comedi_range`, `comedi_polynomial_t`, `comedi_calibration_t`, ...) and
//! the `INSN_*`, `AREF_*`, `SDF_*`, `UNIT_*`, `CR_*` and `COMEDI_SUBD_*` constants. Rerun it
//! after a comedilib upgrade (`--check` tells whether the committed file is stale).
//!
//! # Linking
//! Only with the cargo feature `link` does the build script ask for `-lcomedi` (Debian:
//! `libcomedi-dev` at build time, `libcomedi0` at run time). Without it the crate compiles
//! and its constants and `const fn`s work, but a binary that calls one of the `extern`
//! functions fails to link: keep such calls behind the feature, as `selfsense-comedi` does
//! with its `hardware` feature.
//!
//! # Macros
//! comedi.h's function-like macros, which bindgen cannot translate, are reimplemented as
//! `const fn`: [`cr_pack`], [`cr_pack_flags`], [`cr_chan`], [`cr_range`], [`cr_aref`]. Their
//! unit tests compare with vectors printed by the C macros themselves
//! (`tests/data/cr_pack_vectors.txt`, written by the same script).
//!
//! Everything here is `unsafe` to call; the safe API is the `selfsense-comedi` crate.
#![allow(
    non_camel_case_types,
    non_upper_case_globals,
    non_snake_case,
    missing_docs,
    clippy::all
)]

mod bindings;
pub use bindings::*;

/// `CR_PACK(chan, rng, aref)`: packs a channel, a range index and an analog reference into a
/// chanspec. Bits 0-15 channel, 16-23 range, 24-25 aref, as comedi.h defines it.
pub const fn cr_pack(chan: u32, range: u32, aref: u32) -> u32 {
    ((aref & 0x3) << 24) | ((range & 0xff) << 16) | chan
}

/// `CR_PACK_FLAGS(chan, range, aref, flags)`: [`cr_pack`] plus the flag bits of
/// [`CR_FLAGS_MASK`] (`CR_ALT_FILTER`, `CR_ALT_SOURCE`, `CR_EDGE`, `CR_INVERT`).
pub const fn cr_pack_flags(chan: u32, range: u32, aref: u32, flags: u32) -> u32 {
    cr_pack(chan, range, aref) | (flags & CR_FLAGS_MASK)
}

/// `CR_CHAN(a)`: the channel of a chanspec.
pub const fn cr_chan(chanspec: u32) -> u32 {
    chanspec & 0xffff
}

/// `CR_RANGE(a)`: the range index of a chanspec.
pub const fn cr_range(chanspec: u32) -> u32 {
    (chanspec >> 16) & 0xff
}

/// `CR_AREF(a)`: the analog reference of a chanspec.
pub const fn cr_aref(chanspec: u32) -> u32 {
    (chanspec >> 24) & 0x03
}

#[cfg(test)]
mod tests {
    use super::*;

    const VECTORS: &str = include_str!("../tests/data/cr_pack_vectors.txt");

    fn vectors() -> impl Iterator<Item = [u32; 9]> {
        VECTORS.lines().map(|line| {
            let mut v = [0u32; 9];
            let mut fields = line.split_ascii_whitespace();
            for slot in &mut v {
                *slot = fields
                    .next()
                    .and_then(|f| f.parse().ok())
                    .unwrap_or_else(|| panic!("bad vector line {line:?}"));
            }
            v
        })
    }

    #[test]
    fn cr_macros_match_the_c_preprocessor() {
        let mut n = 0;
        for [chan, range, aref, flags, packed, packed_flags, chan_of, range_of, aref_of] in
            vectors()
        {
            assert_eq!(
                cr_pack(chan, range, aref),
                packed,
                "CR_PACK({chan},{range},{aref})"
            );
            assert_eq!(
                cr_pack_flags(chan, range, aref, flags),
                packed_flags,
                "CR_PACK_FLAGS({chan},{range},{aref},{flags:#x})"
            );
            assert_eq!(cr_chan(packed_flags), chan_of);
            assert_eq!(cr_range(packed_flags), range_of);
            assert_eq!(cr_aref(packed_flags), aref_of);
            n += 1;
        }
        // 8 channels x 6 ranges x 4 arefs x 5 flags, as gen/cr_pack_vectors.c prints.
        assert_eq!(n, 960);
    }

    #[test]
    fn insn_codes_carry_their_direction_bits() {
        // comedi.h: INSN_READ = 0 | INSN_MASK_READ, INSN_WRITE = 1 | INSN_MASK_WRITE.
        assert_eq!(INSN_READ & INSN_MASK_READ, INSN_MASK_READ);
        assert_eq!(INSN_WRITE & INSN_MASK_WRITE, INSN_MASK_WRITE);
        assert_eq!(INSN_READ & INSN_MASK_WRITE, 0);
    }
}
