//! Synthesises the paper's problem and prints the report and the TOML.
use selfsense_synth::{synthesize, SynthOptions, SynthProblem};

fn main() {
    let syn = match synthesize(&SynthProblem::paper(), &SynthOptions::default()) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("synthesis failed: {e}");
            std::process::exit(1);
        }
    };
    println!("{syn}");
    println!("{}", syn.to_toml());
}
