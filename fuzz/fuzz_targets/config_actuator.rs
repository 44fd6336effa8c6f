//! Fuzz target `config_actuator`: see `selfsense_faults::fuzz::config_actuator`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    selfsense_faults::fuzz::config_actuator(data);
});
