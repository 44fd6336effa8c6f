//! What selfsense computes from a recording, offline: the per-experiment metrics of
//! `summary.json` ([`metrics`]: step responses and estimation errors, one streaming pass), the
//! steps and segments found in a daemon recording ([`steps`]), what a grasp did ([`grasp`]), the summary as text tables
//! ([`text`]) and PNG plots ([`plot`]).
//!
//! Never on the RT thread, and not linked by the daemon (the plotting libraries stay out of
//! it). In the workspace it depends on `selfsense-record` (the readers) and
//! `selfsense-telemetry` (the frame); the CLI, the experiment runner and the replay use it.
#![forbid(unsafe_code)]

pub mod grasp;
pub mod metrics;
pub mod plot;
pub mod steps;
pub mod text;

pub use metrics::{
    summarize_recording, ErrorAccumulator, ErrorStats, Metrics, MetricsSpec, StepWindow, Summary,
    Window,
};
pub use plot::{plot_recording, plot_recording_with, PlotError, PlotOptions};
pub use steps::spec_from_recording;
pub use text::{grasp_text, summary_text};
