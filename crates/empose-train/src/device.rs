//! `--device`: where tch runs a training step. The CPU build of libtorch that
//! `scripts/install-libtorch.sh` installs has no CUDA libraries, so the binary
//! links only libtorch's CPU half; CUDA is loaded when a run asks for it
//! (libtorch's CUDA half registers itself when loaded), and a machine without
//! it gets an error that says what is missing, not a binary that cannot start.

use std::sync::OnceLock;

use anyhow::{bail, Result};
use tch::Device;

/// Parses `cpu`, `cuda` or `cuda:N`.
pub fn parse_device(s: &str) -> Result<Device> {
    match s {
        "cpu" => Ok(Device::Cpu),
        "cuda" => Ok(Device::Cuda(0)),
        _ => match s.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(i)) => Ok(Device::Cuda(i)),
            _ => bail!("--device: expected cpu, cuda or cuda:N, found '{s}'"),
        },
    }
}

/// Makes `device` usable: for CUDA, loads libtorch's CUDA half once and checks
/// that the device exists.
pub fn ensure_available(device: Device) -> Result<()> {
    let Device::Cuda(i) = device else { return Ok(()) };
    if let Err(e) = load_cuda() {
        bail!(
            "--device cuda: libtorch's CUDA library does not load ({e}); install libtorch with its CUDA \
             libraries (scripts/install-libtorch.sh --cuda) and run on a machine with an NVIDIA driver"
        );
    }
    let count = tch::Cuda::device_count();
    if i as i64 >= count {
        bail!("--device cuda:{i}: libtorch sees {count} CUDA device(s)");
    }
    Ok(())
}

/// `libtorch_cuda.so`, loaded globally for the rest of the process.
#[allow(unsafe_code)]
fn load_cuda() -> Result<(), String> {
    static CUDA: OnceLock<Result<libloading::os::unix::Library, String>> = OnceLock::new();
    let loaded = CUDA.get_or_init(|| {
        let name = match std::env::var_os("LIBTORCH") {
            Some(dir) => std::path::Path::new(&dir).join("lib/libtorch_cuda.so").into_os_string(),
            None => "libtorch_cuda.so".into(),
        };
        let flags = libloading::os::unix::RTLD_NOW | libloading::os::unix::RTLD_GLOBAL;
        // SAFETY: libtorch_cuda's initialisers only register CUDA with the
        // libtorch already loaded; nothing is called through the handle.
        unsafe { libloading::os::unix::Library::open(Some(&name), flags) }.map_err(|e| e.to_string())
    });
    loaded.as_ref().map(|_| ()).map_err(Clone::clone)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_parse_and_bad_names_say_what_was_expected() {
        assert_eq!(parse_device("cpu").unwrap(), Device::Cpu);
        assert_eq!(parse_device("cuda").unwrap(), Device::Cuda(0));
        assert_eq!(parse_device("cuda:1").unwrap(), Device::Cuda(1));
        for bad in ["gpu", "cuda:", "cuda:x", "CPU"] {
            let e = parse_device(bad).unwrap_err().to_string();
            assert!(e.contains("expected cpu, cuda or cuda:N") && e.contains(bad), "{e}");
        }
    }

    #[test]
    fn cuda_is_refused_with_a_reason_where_it_cannot_run() {
        // On a machine with CUDA and its libraries this passes by succeeding.
        match ensure_available(Device::Cuda(0)) {
            Ok(()) => assert!(tch::Cuda::device_count() >= 1),
            Err(e) => assert!(e.to_string().contains("--device cuda"), "{e}"),
        }
        assert!(ensure_available(Device::Cpu).is_ok());
    }
}
