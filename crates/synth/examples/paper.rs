//! Synthesises the paper's problem (docs/model.md section 4), prints the report and the TOML
//! section, and evaluates the paper's printed K (Eq. 40) on the same problem.
//!
//! `cargo run -p selfsense-synth --example paper [--reduce N] [--backoff B] [--plant-d]`
//! (`--plant-d` synthesises on D(s) alone, without d_p, as the printed gamma suggests.)
use selfsense_synth::{evaluate, paper_controller, synthesize, SynthOptions, SynthProblem, TfExt};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut opts = SynthOptions::default();
    if let Some(i) = args.iter().position(|a| a == "--reduce") {
        opts.reduce_to = args.get(i + 1).and_then(|s| s.parse().ok());
    }
    if let Some(i) = args.iter().position(|a| a == "--backoff") {
        opts.gamma_backoff = args.get(i + 1).and_then(|s| s.parse().ok()).unwrap_or(0.01);
    }
    let mut problem = SynthProblem::paper();
    if args.iter().any(|a| a == "--plant-d") {
        problem.plant.gain = 5.752e-3;
    }
    let syn = match synthesize(&problem, &opts) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("synthesis failed: {e}");
            std::process::exit(1);
        }
    };
    println!("{syn}");
    println!("{}", syn.to_toml());
    match paper_controller()
        .to_state_space()
        .and_then(|k| evaluate(&problem, &k))
    {
        Ok(ev) => println!("paper's K (Eq. 40) on the same problem:\n{ev}"),
        Err(e) => eprintln!("evaluating the paper's K failed: {e}"),
    }
}
