//! The steps and segments of a daemon recording, found in the recording itself: what
//! `selfsense metrics` evaluates when no experiment file says where the steps are.

use std::path::Path;

use selfsense_record::{ReadError, RecordingReader};
use selfsense_telemetry::{events, Mode};

use crate::metrics::{MetricsSpec, StepWindow, Window};

/// The metrics to compute for a daemon recording, read from the recording itself. A segment
/// is a run of rows with the same mode and contact (the observer's flag, or a true force on
/// the simulated plant); each segment of channel 0 longer than 20 ms is an estimation-error
/// window. Every change of `y_ref_m` of at least 10 nm while in control is a step, evaluated
/// up to the next change or the end of its segment.
pub fn spec_from_recording(csv: &Path) -> Result<MetricsSpec, ReadError> {
    #[derive(Clone, Copy)]
    struct Seg {
        mode: Mode,
        contact: bool,
        t0: f64,
    }
    #[derive(Default, Clone)]
    struct Chan {
        seg: Option<Seg>,
        step: Option<(f64, f64, f64)>,
        last_ref: f64,
        last_t: f64,
    }
    let mut reader = RecordingReader::open(csv)?;
    let mut chans: Vec<Chan> = Vec::new();
    let mut spec = MetricsSpec::default();
    let close_step = |spec: &mut MetricsSpec, s: Option<(f64, f64, f64)>, t_end: f64| {
        if let Some((t0, from, to)) = s {
            if t_end - t0 > 0.02
                && (to - from).abs() >= 1e-8
                && !spec.steps.iter().any(|w| w.t_start_s == t0)
            {
                spec.steps.push(StepWindow {
                    t_start_s: t0,
                    t_end_s: t_end,
                    from_m: from,
                    to_m: to,
                    steady_s: None,
                });
            }
        }
    };
    let close_seg = |spec: &mut MetricsSpec, c: usize, s: Option<Seg>, t_end: f64| {
        if let Some(s) = s {
            if c == 0 && t_end - s.t0 > 0.02 {
                spec.error_windows.push(Window {
                    name: format!(
                        "{}{} {:.3}-{:.3} s",
                        s.mode.as_str(),
                        if s.contact { " contact" } else { "" },
                        s.t0,
                        t_end
                    ),
                    t_start_s: s.t0,
                    t_end_s: t_end,
                });
            }
        }
    };
    while let Some(f) = reader.read_frame()? {
        let c = f.channel as usize;
        if chans.len() <= c {
            chans.resize(
                c + 1,
                Chan {
                    last_ref: f64::NAN,
                    ..Chan::default()
                },
            );
        }
        let ch = &mut chans[c];
        // A segment (and the step inside it) ends where the contact changes: the one the
        // observer reports, or on the simulated plant the true one (a force appears), so a
        // step's window never runs into an object the observer has not seen yet.
        let contact =
            f.events & events::CONTACT != 0 || (f.f_true_n.is_finite() && f.f_true_n != 0.0);
        let changed = ch
            .seg
            .is_none_or(|s| s.mode != f.mode || s.contact != contact);
        if changed {
            // The windows end on the segment's last row: this row belongs to the next one.
            close_seg(&mut spec, c, ch.seg, ch.last_t);
            close_step(&mut spec, ch.step.take(), ch.last_t);
            ch.seg = Some(Seg {
                mode: f.mode,
                contact,
                t0: f.t_s,
            });
        }
        if f.mode == Mode::Control && f.y_ref_m.is_finite() {
            let prev = ch.last_ref;
            if !changed && prev.is_finite() && (f.y_ref_m - prev).abs() > 1e-12 {
                close_step(&mut spec, ch.step.take(), ch.last_t);
                ch.step = Some((f.t_s, prev, f.y_ref_m));
            }
        }
        ch.last_ref = f.y_ref_m;
        ch.last_t = f.t_s;
    }
    for (c, ch) in chans.iter_mut().enumerate() {
        close_step(&mut spec, ch.step.take(), ch.last_t);
        close_seg(&mut spec, c, ch.seg, ch.last_t);
    }
    Ok(spec)
}
