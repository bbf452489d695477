//! Live EM-POSE: sensors in over the network, poses out to apps. The packet
//! format a tracker sends (`packet`, docs/stream.md), the assembly of frames
//! from packets that arrive late, twice, out of order, split or not at all
//! (`assembler`), the server that runs the causal estimator on them, the
//! crash-safe recording of what arrives (`record`), `replay`, and the browser
//! viewer's HTTP side (`view`), and poses as VMC over OSC (`vmc`).
//! The packet parser and the assembler take any bytes without panicking
//! (fuzzed: `fuzz/fuzz_targets/stream_packet.rs`).

pub mod assembler;
pub mod packet;
pub mod record;
pub mod replay;
pub mod server;
pub mod view;
pub mod vmc;

pub use assembler::{Assembler, AssemblerSettings, Counts, Frame};
pub use packet::{Packet, PacketError, SensorSample, Status};
pub use replay::{Faults, ReplayCounts};
pub use server::{serve, Bound, Endpoint, ServerSettings, StreamStats, View};
