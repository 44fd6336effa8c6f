//! Fuzz target `record_reader`: see `selfsense_faults::fuzz::record_reader`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    selfsense_faults::fuzz::record_reader(data);
});
