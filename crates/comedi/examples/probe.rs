//! Prints what a Comedi device offers and a suggested `[backend.comedi]` section.
//!
//! `cargo run -p selfsense-comedi --features hardware --example probe [/dev/comediN]`
//! prints the same report as `selfsense probe`.
//! `probe /dev/comediN --read-ai 0,1` instead prints the raw codes of those channels of the
//! first AI subdevice (range 0, ground), one `@@AI chN=CODE` line each, writing nothing:
//! the VM test uses it to check what the daemon left on the (looped-back) outputs.
//! Exit code 1 if the device cannot be probed or read.

use std::path::PathBuf;
use std::process::ExitCode;

use selfsense_comedi::{RawDevice, SubdeviceKind};

fn read_ai(device: &std::path::Path, list: &str) -> Result<(), String> {
    let mut dev = RawDevice::open(device, "device").map_err(|e| e.to_string())?;
    let ai = (0..dev.n_subdevices())
        .find(|&s| dev.subdevice_kind(s) == Some(SubdeviceKind::Ai))
        .ok_or("no AI subdevice")?;
    for ch in list.split(',') {
        let ch: u32 = ch
            .trim()
            .parse()
            .map_err(|_| format!("bad channel {ch:?}"))?;
        let code = dev.data_read(ai, ch, 0, 0).map_err(|e| e.to_string())?;
        println!("@@AI ch{ch}={code}");
    }
    Ok(())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let device = args
        .first()
        .map_or_else(|| PathBuf::from("/dev/comedi0"), PathBuf::from);
    if args.get(1).map(String::as_str) == Some("--read-ai") {
        return match read_ai(&device, args.get(2).map_or("0", String::as_str)) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("probe: {e}");
                ExitCode::FAILURE
            }
        };
    }
    match selfsense_comedi::probe(&device) {
        Ok(report) => {
            print!("{report}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("probe: {e}");
            ExitCode::FAILURE
        }
    }
}
