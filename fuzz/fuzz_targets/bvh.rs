//! The BVH reader must return Ok or Err for every input, never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(bvh) = empose_motion::Bvh::parse(text) {
            // Whatever parses must also pose and write back.
            for f in 0..bvh.frames().min(4) {
                let _ = bvh.world(f);
            }
            let _ = empose_motion::Bvh::parse(&bvh.to_text());
        }
    }
});
