//! The pose prior reader must return Ok or Err for every input, never panic (the body is shared
//! with the corpus replay test: `empose_fuzz_targets::prior`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    empose_fuzz_targets::prior(data);
});
