//! Fuzz target `proto_request`: see `selfsense_faults::fuzz::proto_request`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    selfsense_faults::fuzz::proto_request(data);
});
