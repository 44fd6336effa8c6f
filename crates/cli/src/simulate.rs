//! `selfsense simulate`: an experiment on the simulated plant, offline.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use selfsense_analysis::{Metrics, MetricsSpec, StepWindow, Window};
use selfsense_experiment::Experiment;
use selfsense_record::{CsvRecorder, RecorderOptions, RecordingInfo};

/// The software version recorded in every recording.
pub fn software_version() -> String {
    format!("selfsense {}", env!("CARGO_PKG_VERSION"))
}

/// Runs `experiment` and writes `out/recording.csv`, its sidecar and `out/summary.json`;
/// prints the summary. Returns the summary's path.
pub fn run(experiment: &Path, model: Option<&Path>, out: &Path, plot: bool) -> Result<PathBuf> {
    let exp = Experiment::load_with_model(experiment, model)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let info = RecordingInfo {
        experiment: exp.raw.name.clone(),
        software_version: software_version(),
        sample_rate_hz: 1.0 / exp.plan.ts_s,
        channels: (0..exp.channels() as u8).collect(),
        config: format!(
            "# experiment {}\n{}\n# model {}\n{}",
            exp.path.display(),
            exp.text,
            exp.plan.source.display(),
            exp.plan.text
        ),
    };
    let spec = MetricsSpec {
        steps: exp
            .raw
            .metrics
            .step
            .iter()
            .map(|s| StepWindow {
                t_start_s: s.t_start_s,
                t_end_s: s.t_end_s,
                from_m: s.from_um * 1e-6,
                to_m: s.to_um * 1e-6,
                steady_s: None,
            })
            .collect(),
        error_windows: exp
            .raw
            .metrics
            .window
            .iter()
            .map(|w| Window {
                name: w.name.clone(),
                t_start_s: w.t_start_s,
                t_end_s: w.t_end_s,
            })
            .collect(),
    };
    let mut metrics = Metrics::new(spec).context("the experiment's [metrics]")?;
    let mut rec = CsvRecorder::create(out, "recording", &info, RecorderOptions::ATOMIC)
        .with_context(|| format!("starting the recording in {}", out.display()))?;
    eprintln!(
        "simulating {} ({} ticks at {} Hz) ...",
        exp.raw.name,
        exp.ticks,
        1.0 / exp.plan.ts_s
    );
    let stats = exp.run(&mut |f| {
        metrics.push(f);
        rec.write_frame(f).map_err(|e| e.to_string())
    })?;
    rec.finish().context("closing the recording")?;
    let mut summary = serde_json::to_value(metrics.finish(stats.wall_s))?;
    if let Some(obj) = summary.as_object_mut() {
        obj.insert("experiment".into(), exp.raw.name.clone().into());
        obj.insert("description".into(), exp.raw.description.clone().into());
        obj.insert(
            "realtime_factor".into(),
            (stats.ticks as f64 * exp.plan.ts_s / stats.wall_s.max(1e-9)).into(),
        );
    }
    let path = out.join("summary.json");
    let tmp = out.join(".summary.json.partial");
    std::fs::write(&tmp, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
    println!("{}", crate::report::summary_table(&summary));
    println!("recording: {}", out.join("recording.csv").display());
    println!("summary:   {}", path.display());
    if plot {
        for png in selfsense_analysis::plot_recording(&out.join("recording.csv"), out)? {
            println!("plot:      {}", png.display());
        }
    }
    Ok(path)
}
