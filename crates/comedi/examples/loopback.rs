//! End-to-end check of the Comedi backend against a real driver whose AO channels loop back
//! to the AI channels of the same number (the kernel's `comedi_test`), used by
//! `scripts/comedi-vm-test.sh` inside the PREEMPT_RT guest.
//!
//! `loopback DEVICE [RATE_HZ] [SECONDS] [RT_PRIO]` checks, printing `@@` lines:
//! - the open errors name their config key and what the card offers;
//! - the calibration polynomials comedilib gives agree with the linear range;
//! - one exchange samples first and then writes (the AI word of tick k is the AO word of
//!   tick k-1), codes and volts equal comedilib's `comedi_from_phys` / `comedi_to_phys`;
//! - the clamp at `u_max_v` and NaN -> 0 V;
//! - a periodic loop at RATE_HZ (SCHED_FIFO at RT_PRIO if > 0) reads back every write, and
//!   its wake-up lateness and exchange duration;
//! - drop, and a panic unwinding through the owner, leave the code of 0 V on every AO.
//!
//! Exit code 0 and `@@LOOPBACK PASS` when every check holds, else 1 and `@@LOOPBACK FAIL`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use selfsense_comedi::{reference, ComediConfig, ComediDaq, Conversion, LinearRange, RawDevice};
use selfsense_hal::{Daq, Inputs, Outputs};

const U_MAX_V: f64 = 150.0;

struct Checks {
    failed: u32,
}

impl Checks {
    fn check(&mut self, ok: bool, what: &str) {
        if ok {
            println!("@@OK {what}");
        } else {
            println!("@@FAIL {what}");
            self.failed += 1;
        }
    }
}

fn config(device: &Path) -> ComediConfig {
    let text = format!(
        r#"
        device = "{}"
        io_error_limit = 3

        [[channel]]
        hv_gain_v_per_v = 20.0
        ai = {{ subdevice = 0, channel = 0, range = 0 }}
        ao = {{ subdevice = 1, channel = 0, range = 0 }}

        [[channel]]
        hv_gain_v_per_v = -20.0
        uo_sign = -1
        uo_offset_v = 0.1
        ai = {{ channel = 1, range = {{ min_v = -4.0, max_v = 4.0 }} }}
        ao = {{ channel = 1, range = {{ min_v = -10.0, max_v = 10.0 }} }}
        "#,
        device.display()
    );
    toml::from_str(&text).expect("built-in config parses")
}

fn expect_open_error(c: &mut Checks, cfg: &ComediConfig, u_max: f64, key: &str, needle: &str) {
    match ComediDaq::open(cfg, u_max) {
        Ok(_) => c.check(false, &format!("open must fail for {key}")),
        Err(e) => {
            let msg = e.to_string();
            println!("@@ERRMSG {msg}");
            c.check(
                msg.contains(key) && msg.contains(needle),
                &format!("error names {key} and says {needle:?}"),
            );
        }
    }
}

fn open_errors(c: &mut Checks, device: &Path) {
    let mut cfg = config(device);
    cfg.device = PathBuf::from("/dev/comedi9");
    expect_open_error(c, &cfg, U_MAX_V, "backend.comedi.device", "does not exist");

    let mut cfg = config(device);
    cfg.channel[0].ai.channel = 99;
    expect_open_error(
        c,
        &cfg,
        U_MAX_V,
        "backend.comedi.channel[0].ai.channel",
        "channels 0 to 7",
    );

    let mut cfg = config(device);
    cfg.channel[0].ai.subdevice = Some(1);
    expect_open_error(
        c,
        &cfg,
        U_MAX_V,
        "backend.comedi.channel[0].ai.subdevice",
        "is AO, not AI",
    );

    let mut cfg = config(device);
    cfg.channel[1].ao.range = selfsense_comedi::RangeSpec::Index(7);
    expect_open_error(
        c,
        &cfg,
        U_MAX_V,
        "backend.comedi.channel[1].ao.range",
        "0: [-10, 10] V, 1: [-5, 5] V",
    );

    let mut cfg = config(device);
    cfg.channel[1].ai.range = selfsense_comedi::RangeSpec::Volts {
        min_v: -20.0,
        max_v: 20.0,
    };
    expect_open_error(
        c,
        &cfg,
        U_MAX_V,
        "backend.comedi.channel[1].ai.range",
        "no range contains",
    );

    // +/-10 V at the card times 20 is +/-200 V: a 250 V limit cannot be reached.
    expect_open_error(
        c,
        &config(device),
        250.0,
        "backend.comedi.channel[0].ao.range",
        "limits.u_max_v = 250",
    );
}

fn linear_of(conv: &Conversion, min: f64, max: f64, maxdata: u32) -> LinearRange {
    match conv {
        Conversion::Linear(r) => *r,
        Conversion::Polynomial(_) => LinearRange { min, max, maxdata },
    }
}

fn read_ai(device: &Path, chan: u32, range: u32) -> Option<u32> {
    let mut raw = RawDevice::open(device, "device").ok()?;
    raw.data_read(0, chan, range, 0).ok()
}

fn stats(name: &str, v: &mut [f64]) {
    if v.is_empty() {
        return;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let mean = v.iter().sum::<f64>() / n as f64;
    let q = |p: f64| v[((n as f64 * p) as usize).min(n - 1)];
    println!(
        "@@LOOP {name}: n={n} mean={mean:.1} us p50={:.1} us p99={:.1} us p99.9={:.1} us max={:.1} us",
        q(0.5),
        q(0.99),
        q(0.999),
        v[n - 1]
    );
}

fn set_realtime(prio: i32) {
    if prio <= 0 {
        return;
    }
    // SAFETY: plain syscalls on this process with valid arguments.
    unsafe {
        if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) != 0 {
            println!("@@WARN mlockall failed");
        }
        let p = libc::sched_param {
            sched_priority: prio,
        };
        if libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) != 0 {
            println!("@@WARN sched_setscheduler(SCHED_FIFO, {prio}) failed");
        }
    }
}

fn now_ns() -> i64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid out-pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut t) };
    t.tv_sec * 1_000_000_000 + t.tv_nsec
}

fn sleep_until_ns(t: i64) {
    let ts = libc::timespec {
        tv_sec: t / 1_000_000_000,
        tv_nsec: t % 1_000_000_000,
    };
    // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

// Channel indices address the backend, the config and the expectations at once.
#[allow(clippy::needless_range_loop)]
fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let device = PathBuf::from(args.get(1).map_or("/dev/comedi0", String::as_str));
    let rate_hz: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(2000.0);
    let seconds: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(5.0);
    let prio: i32 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(80);
    let mut c = Checks { failed: 0 };

    open_errors(&mut c, &device);

    let cfg = config(&device);
    let mut daq = match ComediDaq::open(&cfg, U_MAX_V) {
        Ok(d) => d,
        Err(e) => {
            println!("@@FAIL open: {e}");
            println!("@@LOOPBACK FAIL");
            return ExitCode::FAILURE;
        }
    };
    println!("@@INFO calibration: {}", daq.calibration());
    let n = daq.channels();
    c.check(n == 2, "two channels");
    // The AI of channel 1 asked for [-4, 4] V: the narrowest range containing it is [-5, 5].
    let ai_ranges = [(-10.0, 10.0, 0u32), (-5.0, 5.0, 1u32)];
    let mut ai_lin = Vec::new();
    let mut ao_lin = Vec::new();
    let mut zero = Vec::new();
    for i in 0..n {
        let s = *daq.scaling(i).expect("channel exists");
        let (ai_src, ao_src) = daq.calibration_source(i).expect("channel exists");
        println!(
            "@@INFO channel {i}: AI {ai_src}, AO {ao_src}, zero code {}",
            s.zero_code
        );
        println!("@@INFO channel {i}: AI {:?}", s.ai);
        println!("@@INFO channel {i}: AO {:?}", s.ao);
        let (lo, hi, _) = ai_ranges[i];
        let ai = linear_of(&s.ai, lo, hi, s.ai_maxdata);
        let ao = linear_of(&s.ao, -10.0, 10.0, s.ao_maxdata);
        // comedilib's hardcal polynomial and the linear range must describe the same line.
        let lin_ai = Conversion::Linear(ai);
        let worst = (0..=s.ai_maxdata)
            .step_by(7)
            .map(|k| (s.ai.to_volts(k) - lin_ai.to_volts(k)).abs())
            .fold(0.0, f64::max);
        c.check(
            worst < 1e-9,
            &format!("channel {i}: AI conversion = linear range (worst {worst:e} V)"),
        );
        let lin_ao = Conversion::Linear(ao);
        let off = (0..=2000)
            .map(|k| -10.0 + 20.0 * f64::from(k) / 2000.0 + 1e-7)
            .filter(|&v| {
                s.ao.from_volts(v, s.ao_maxdata, 0)
                    .abs_diff(lin_ao.from_volts(v, s.ao_maxdata, 0))
                    > 0
            })
            .count();
        c.check(
            off == 0,
            &format!(
                "channel {i}: AO conversion = comedi_from_phys on 2001 voltages ({off} differ)"
            ),
        );
        c.check(
            s.zero_code == reference::from_phys(0.0, &ao),
            &format!("channel {i}: zero code = comedi_from_phys(0 V)"),
        );
        ai_lin.push(ai);
        ao_lin.push(ao);
        zero.push(s.zero_code);
    }
    c.check(
        zero.iter().all(|&z| z == 32768),
        "0 V is the mid-scale code 32768 on +/-10 V, 16 bit",
    );

    let mut inputs = Inputs::default();
    let mut outputs = Outputs::default();
    let gains = [20.0, -20.0];
    let signs = [1.0, -1.0];
    let offsets = [0.0, 0.1];
    let uo_of =
        |i: usize, code: u32| signs[i] * (reference::to_phys(code, &ai_lin[i]) - offsets[i]);

    // Tick 1: reads see what open wrote (the safe state), then writes 100 V / -50 V.
    outputs.u_volts[..2].copy_from_slice(&[100.0, -50.0]);
    let r = daq.exchange(&outputs, &mut inputs);
    c.check(r.is_ok(), "exchange 1");
    for i in 0..n {
        c.check(
            daq.last_ai_code(i) == Some(zero[i]),
            &format!("tick 1 ch{i}: AI reads the 0 V code written at open"),
        );
        c.check(
            (inputs.uo_volts[i] - uo_of(i, zero[i])).abs() < 1e-12,
            &format!("tick 1 ch{i}: U_o = sign (comedi_to_phys - offset)"),
        );
        let want = reference::from_phys(outputs.u_volts[i] / gains[i], &ao_lin[i]);
        c.check(
            daq.last_ao_code(i) == Some(want),
            &format!("tick 1 ch{i}: AO code {want} = comedi_from_phys(U / gain)"),
        );
    }
    let prev: Vec<u32> = (0..n).map(|i| daq.last_ao_code(i).unwrap_or(0)).collect();
    // Tick 2: reads see tick 1's writes (sample first, then write, in one insn list).
    outputs.u_volts[..2].copy_from_slice(&[1e6, f64::NAN]);
    c.check(daq.exchange(&outputs, &mut inputs).is_ok(), "exchange 2");
    for i in 0..n {
        c.check(
            daq.last_ai_code(i) == Some(prev[i]),
            &format!("tick 2 ch{i}: AI reads tick 1's AO code {}", prev[i]),
        );
        println!(
            "@@INFO tick 2 ch{i}: U_o = {:.6} V (AI code {})",
            inputs.uo_volts[i], prev[i]
        );
        c.check(
            (inputs.uo_volts[i] - uo_of(i, prev[i])).abs() < 1e-12,
            &format!("tick 2 ch{i}: U_o from comedi_to_phys"),
        );
    }
    c.check(
        daq.last_ao_code(0) == Some(reference::from_phys(U_MAX_V / 20.0, &ao_lin[0])),
        "1 MV is clamped to u_max_v = 150 V before conversion",
    );
    c.check(
        daq.last_ao_code(1) == Some(zero[1]),
        "NaN is written as 0 V",
    );

    // Periodic loop.
    set_realtime(prio);
    let period_ns = (1e9 / rate_hz) as i64;
    let ticks = (seconds * rate_hz) as usize;
    let mut late = Vec::with_capacity(ticks);
    let mut dur = Vec::with_capacity(ticks);
    let mut mismatches = 0usize;
    let mut errors = 0usize;
    let mut last = [0u32; 2];
    let mut next = now_ns() + period_ns;
    let wall = Instant::now();
    for k in 0..ticks {
        sleep_until_ns(next);
        let t0 = now_ns();
        let phase = k as f64 / rate_hz * 2.0 * std::f64::consts::PI * 5.0;
        outputs.u_volts[0] = 140.0 * phase.sin();
        outputs.u_volts[1] = 140.0 * phase.cos();
        match daq.exchange(&outputs, &mut inputs) {
            Ok(()) => {
                if k > 0
                    && (daq.last_ai_code(0) != Some(last[0])
                        || daq.last_ai_code(1) != Some(last[1]))
                {
                    mismatches += 1;
                }
            }
            Err(_) => errors += 1,
        }
        last = [
            daq.last_ao_code(0).unwrap_or(0),
            daq.last_ao_code(1).unwrap_or(0),
        ];
        let t1 = now_ns();
        late.push((t0 - next) as f64 / 1e3);
        dur.push((t1 - t0) as f64 / 1e3);
        next += period_ns;
        // Missed periods are skipped, not caught up in a burst.
        while next < t1 {
            next += period_ns;
        }
    }
    let wall = wall.elapsed().as_secs_f64();
    println!("@@LOOP rate={rate_hz} Hz ticks={ticks} wall={wall:.2} s (nominal {seconds} s) prio={prio} errors={errors} readback_mismatches={mismatches}");
    stats("wakeup latency", &mut late);
    stats("exchange (1 comedi_do_insnlist)", &mut dur);
    c.check(errors == 0, "periodic loop: no I/O error");
    c.check(
        mismatches == 0,
        "periodic loop: every tick reads back the previous tick's writes",
    );

    // I/O errors in the tick: another handle locks the AO subdevice, so the writes fail in
    // the kernel. Each failed tick is an event; the third in a row (io_error_limit = 3) is
    // fatal, and then the backend tries the safe state (which the lock also refuses).
    match RawDevice::open(&device, "device") {
        Ok(mut locker) => {
            c.check(
                locker.lock(1).is_ok(),
                "a second handle locks the AO subdevice",
            );
            outputs.u_volts[..2].copy_from_slice(&[30.0, 30.0]);
            for k in 1..=3u32 {
                match daq.exchange(&outputs, &mut inputs) {
                    Ok(()) => c.check(false, &format!("locked tick {k} must fail")),
                    Err(e) => {
                        println!("@@INFO locked tick {k}: {e} (kind {:?})", e.kind);
                        c.check(
                            e.consecutive == k && e.is_fatal() == (k == 3),
                            &format!(
                                "locked tick {k}: failure {k} in a row, fatal only at the limit"
                            ),
                        );
                    }
                }
            }
            c.check(locker.unlock(1).is_ok(), "unlock");
            c.check(
                daq.exchange(&outputs, &mut inputs).is_ok(),
                "the tick after the unlock succeeds",
            );
            c.check(daq.io_errors_total() == 3, "three failed ticks counted");
        }
        Err(e) => c.check(false, &format!("second handle: {e}")),
    }

    // Stop: dropping the backend writes the 0 V code.
    drop(daq);
    let after: Vec<Option<u32>> = (0..2)
        .map(|i| read_ai(&device, i as u32, ai_ranges[i].2))
        .collect();
    println!("@@INFO after drop AI codes: {after:?}");
    c.check(
        after.iter().zip(&zero).all(|(a, z)| *a == Some(*z)),
        "drop writes the 0 V code on every AO",
    );

    // Crash: a panic that unwinds through the owner does the same.
    let cfg2 = config(&device);
    std::panic::set_hook(Box::new(|_| println!("@@INFO (intentional panic)")));
    let r = std::panic::catch_unwind(move || {
        let mut d = ComediDaq::open(&cfg2, U_MAX_V).expect("reopen");
        let mut o = Outputs::default();
        o.u_volts[..2].copy_from_slice(&[120.0, 120.0]);
        let mut i = Inputs::default();
        d.exchange(&o, &mut i).expect("exchange");
        panic!("simulated crash in the loop");
    });
    let _ = std::panic::take_hook();
    c.check(r.is_err(), "the simulated crash panicked");
    let after: Vec<Option<u32>> = (0..2)
        .map(|i| read_ai(&device, i as u32, ai_ranges[i].2))
        .collect();
    c.check(
        after.iter().zip(&zero).all(|(a, z)| *a == Some(*z)),
        "a panic unwinding past the backend leaves 0 V",
    );

    if c.failed == 0 {
        println!("@@LOOPBACK PASS");
        ExitCode::SUCCESS
    } else {
        println!("@@LOOPBACK FAIL ({} checks failed)", c.failed);
        ExitCode::FAILURE
    }
}
