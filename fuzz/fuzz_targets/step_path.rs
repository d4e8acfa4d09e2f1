#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| driveline_fuzz::step_path(data));
