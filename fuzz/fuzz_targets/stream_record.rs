//! The stream recording reader (`stream --record`, read by `infer`) must take any bytes without a
//! panic (the body is shared with the corpus replay test: `empose_fuzz_targets::stream_record`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    empose_fuzz_targets::stream_record(data);
});
