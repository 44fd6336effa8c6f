//! Putting the input rows on the observer's tick grid: the sample-period check (or explicit
//! resampling), missing samples (an error, or bridged), and the timing of the U column.

use selfsense_telemetry::Mode;

use crate::input::{InputFormat, RawSample, Signals};
use crate::ReplayError;

/// What to do with missing samples (a gap of whole periods in the time column, or ticks
/// missing from a recording: frames the recorder dropped).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum GapPolicy {
    /// A gap is an error naming the line: the observer's state over it is unknown.
    #[default]
    Error,
    /// Step the observer over the missing ticks as over a charge-amplifier reset (U held,
    /// `resetting` true: the model bridges the charge, F held); no output row for them.
    Bridge,
}

/// Which voltage the U column holds on each row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum UTiming {
    /// The voltage held on the piezo over the interval that ended at the row's sample (what
    /// an ADC reading U together with U_o sees, and the recording format's `u_v`): fed to the
    /// observer as is.
    #[default]
    Held,
    /// The voltage written at the row's instant (a logged command): the observer's input on
    /// row k is the column's value on row k-1 (0 V before the first row).
    Written,
}

/// How rows are put on the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridOptions {
    /// The config's sample period, s.
    pub ts_s: f64,
    /// How far a row's time may lie from the grid `t_0 + n Ts`, as a fraction of `Ts`.
    pub tolerance: f64,
    /// Interpolate linearly onto `t_0 + k Ts` instead of checking the period.
    pub resample: bool,
    /// Missing samples.
    pub gaps: GapPolicy,
    /// The U column's timing.
    pub u_timing: UTiming,
    /// The period of a tick-only input (`--tick-period-s`), s.
    pub tick_period_s: Option<f64>,
}

/// One observer tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Sample {
    pub tick: u64,
    pub t_s: f64,
    pub sig: Signals,
    /// False for a bridged missing tick (stepped, not written).
    pub output: bool,
}

impl Sample {
    fn from_raw(r: &RawSample, tick: u64) -> Self {
        Sample {
            tick,
            t_s: r.t_s,
            sig: r.sig,
            output: true,
        }
    }
}

/// The grid stage: [`Grid::feed`] one raw row, then [`Grid::pop`] until `None`.
pub(crate) struct Grid {
    o: GridOptions,
    path: String,
    time_column: String,
    format: InputFormat,
    /// First row: its time and tick.
    origin: Option<(f64, u64)>,
    prev: Option<RawSample>,
    /// Grid index of the previous row.
    n_prev: u64,
    rows: u64,
    /// Check mode: bridged ticks still to emit (`gap.0 .. gap.1`) before `cur`.
    gap: (u64, u64),
    cur: Option<(RawSample, u64)>,
    /// Resample mode: the next grid index and the segment `[a, b]` it falls in.
    next_k: u64,
    seg: Option<(RawSample, RawSample)>,
    /// The U column's previous value (for [`UTiming::Written`]).
    last_u_col: f64,
    bridged: u64,
    /// The row before `cur` (its U and U_o are held over a bridged gap).
    held: Option<RawSample>,
}

impl Grid {
    pub fn new(o: GridOptions, path: &str, time_column: &str, format: InputFormat) -> Self {
        Grid {
            o,
            path: path.to_owned(),
            time_column: time_column.to_owned(),
            format,
            origin: None,
            prev: None,
            n_prev: 0,
            rows: 0,
            gap: (0, 0),
            cur: None,
            next_k: 0,
            seg: None,
            last_u_col: 0.0,
            bridged: 0,
            held: None,
        }
    }

    /// Ticks stepped over missing samples so far.
    pub fn bridged(&self) -> u64 {
        self.bridged
    }

    fn err(&self, line: u64, column: &str, message: String) -> ReplayError {
        ReplayError::input(&self.path, line, column, message)
    }

    fn period_error(&self, r: &RawSample, t0: f64, off: f64) -> ReplayError {
        let ts = self.o.ts_s;
        let seen = if self.rows > 0 {
            format!(
                "; its rows so far are {:.6} us apart on average",
                (self.prev.map_or(t0, |p| p.t_s) - t0) / self.rows.max(1) as f64 * 1e6
            )
        } else {
            String::new()
        };
        self.err(
            r.line,
            &self.time_column,
            format!(
                "t = {} s is {:.3} periods off the config's grid (t0 + n x {} us, {} Hz; tolerance {} of a period){seen}: replay with a config at the input's rate, pass --resample, or widen --period-tolerance",
                r.t_s,
                off / ts,
                ts * 1e6,
                1.0 / ts,
                self.o.tolerance
            ),
        )
    }

    /// Takes the next input row (in file order). Errors: time not increasing, off the grid,
    /// missing samples under [`GapPolicy::Error`].
    pub fn feed(&mut self, r: RawSample) -> Result<(), ReplayError> {
        let ts = self.o.ts_s;
        if let Some(p) = &self.prev {
            if r.t_s <= p.t_s {
                return Err(self.err(
                    r.line,
                    &self.time_column,
                    format!(
                        "time {} s does not come after the previous row's {} s (line {}): time must increase",
                        r.t_s, p.t_s, p.line
                    ),
                ));
            }
            if let (Some(a), Some(b)) = (p.tick, r.tick) {
                if b <= a && self.format == InputFormat::Recording {
                    return Err(self.err(
                        r.line,
                        "tick",
                        format!("tick {b} does not come after the previous row's {a}"),
                    ));
                }
            }
        }
        let (t0, tick0) = *self.origin.get_or_insert((r.t_s, r.tick.unwrap_or(0)));
        if self.o.resample {
            match self.seg.take() {
                None => self.seg = Some((r, r)),
                Some((_, b)) => self.seg = Some((b, r)),
            }
            self.prev = Some(r);
            self.rows += 1;
            return Ok(());
        }
        // The grid index of this row.
        let n = match (self.format, r.tick) {
            (InputFormat::Recording, Some(t)) => t - tick0,
            _ => ((r.t_s - t0) / ts).round().max(0.0) as u64,
        };
        let off = (r.t_s - t0) - n as f64 * ts;
        if off.abs() > self.o.tolerance * ts {
            return Err(self.period_error(&r, t0, off));
        }
        if self.rows == 1 && n != 1 && self.format != InputFormat::Recording {
            // The first interval is not one period: the input's rate differs (a gap this
            // early is far less likely than another sample rate).
            let dt = r.t_s - t0;
            return Err(self.err(
                r.line,
                &self.time_column,
                format!(
                    "the input's sample period is {} us (its first two rows), the config's is {} us ({} Hz): replay with a config at the input's rate, or pass --resample",
                    dt * 1e6,
                    ts * 1e6,
                    1.0 / ts
                ),
            ));
        }
        if self.prev.is_some() {
            if n <= self.n_prev {
                return Err(self.period_error(&r, t0, r.t_s - self.prev.map_or(t0, |p| p.t_s)));
            }
            let missing = n - self.n_prev - 1;
            if missing > 0 {
                let p = self.prev.map_or(t0, |p| p.t_s);
                match self.o.gaps {
                    GapPolicy::Error => {
                        let column = if self.format == InputFormat::Recording {
                            "tick"
                        } else {
                            self.time_column.as_str()
                        };
                        return Err(self.err(
                            r.line,
                            column,
                            format!(
                                "{missing} samples missing between t = {p} s and t = {} s{}: the observer's state over a gap is unknown; pass --gaps bridge to step over it as over a charge-amplifier reset",
                                r.t_s,
                                if self.format == InputFormat::Recording {
                                    " (frames the recorder dropped)"
                                } else {
                                    ""
                                }
                            ),
                        ));
                    }
                    GapPolicy::Bridge => self.gap = (self.n_prev + 1, n),
                }
            }
        }
        self.n_prev = n;
        self.cur = Some((r, n));
        self.held = self.prev;
        self.prev = Some(r);
        self.rows += 1;
        Ok(())
    }

    fn timed(&mut self, mut s: Sample) -> Sample {
        if self.o.u_timing == UTiming::Written {
            std::mem::swap(&mut s.sig.u_v, &mut self.last_u_col);
        }
        s
    }

    /// The next tick to step, if the rows fed so far give one.
    pub fn pop(&mut self) -> Option<Sample> {
        let ts = self.o.ts_s;
        let (t0, tick0) = self.origin?;
        if self.o.resample {
            let (a, b) = self.seg?;
            let tg = t0 + self.next_k as f64 * ts;
            if tg > b.t_s {
                return None;
            }
            let w = if b.t_s > a.t_s {
                ((tg - a.t_s) / (b.t_s - a.t_s)).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let lerp = |x: f64, y: f64| if w == 1.0 { y } else { x + w * (y - x) };
            let (a, b) = (a.sig, b.sig);
            let s = Sample {
                tick: self.next_k,
                t_s: tg,
                sig: Signals {
                    u_v: lerp(a.u_v, b.u_v),
                    uo_v: lerp(a.uo_v, b.uo_v),
                    y_ref_m: lerp(a.y_ref_m, b.y_ref_m),
                    f_ref_n: lerp(a.f_ref_n, b.f_ref_n),
                    y_ext_m: lerp(a.y_ext_m, b.y_ext_m),
                    f_ext_n: lerp(a.f_ext_n, b.f_ext_n),
                    resetting: a.resetting || b.resetting,
                    events: b.events,
                    mode: b.mode,
                    recorded: None,
                },
                output: true,
            };
            self.next_k += 1;
            return Some(self.timed(s));
        }
        if self.gap.0 < self.gap.1 {
            let n = self.gap.0;
            self.gap.0 += 1;
            self.bridged += 1;
            let p = self.prev_before_gap();
            let mut s = Sample::from_raw(&p, tick0 + n);
            s.t_s = t0 + n as f64 * ts;
            s.sig.resetting = true;
            s.sig.recorded = None;
            s.output = false;
            return Some(self.timed(s));
        }
        let (r, n) = self.cur.take()?;
        let tick = r.tick.unwrap_or(tick0 + n);
        Some(self.timed(Sample::from_raw(&r, tick)))
    }

    /// The row before the current one (its U and U_o are held over a bridged gap).
    fn prev_before_gap(&self) -> RawSample {
        self.held.unwrap_or(RawSample {
            line: 0,
            tick: None,
            t_s: 0.0,
            sig: Signals {
                u_v: 0.0,
                uo_v: 0.0,
                y_ref_m: f64::NAN,
                f_ref_n: f64::NAN,
                y_ext_m: f64::NAN,
                f_ext_n: f64::NAN,
                resetting: true,
                events: 0,
                mode: Mode::Observe,
                recorded: None,
            },
        })
    }
}
