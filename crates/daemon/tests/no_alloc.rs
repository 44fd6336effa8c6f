//! The daemon's whole tick allocates nothing: `LoopTask::tick` over the simulated plant with
//! the paper's model (engine tick, observer, controller, output stage), commands drained from
//! the mailbox and applied (mode switches, a new reference whose old waveform goes back
//! through the garbage queue, the simulated contact, a charge-amplifier reset, a live fault
//! table, an injected compute delay), telemetry
//! pushed into the ring (with the ring full, so the drop path runs too), the overrun fault,
//! and the shutdown ramp. A counting global allocator sees every allocation of the process;
//! this binary holds one test so that nothing else allocates meanwhile.

use std::alloc::System;
use std::path::Path;
use std::sync::Arc;

use selfsense_daemon::config;
use selfsense_daemon::task::{LoopTask, RtCommand, RtShared, SimContact};
use selfsense_engine::{Command, Engine, Waveform};
use selfsense_plant::{FaultInjection, FaultWindow, SimulatedPlant};
use selfsense_rt::ring::{command_mailbox, telemetry_ring};
use selfsense_rt::runner::{Task, TickControl};
use selfsense_rt::TickInfo;
use selfsense_telemetry::{Frame, Mode};
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

#[test]
fn the_whole_tick_allocates_nothing() {
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/selfsensed-gripper.toml");
    let plan = config::load(&cfg).unwrap();
    let config::BackendPlan::Sim(params) = &plan.backend else {
        panic!("the gripper config is simulated")
    };
    let plant = SimulatedPlant::new(plan.sample_rate_hz(), params).unwrap();
    let engine = Engine::new(plant, &plan.channels, plan.engine).unwrap();
    let (ttx, mut trx) = telemetry_ring::<Frame>(1024);
    let (mut ctx, crx) = command_mailbox::<RtCommand>(64);
    let (gtx, mut grx) = command_mailbox(64);
    let shared = Arc::new(RtShared::default());
    let mut task = LoopTask::new(engine, crx, gtx, ttx, shared.clone(), 5);
    let mut info = TickInfo {
        period_ns: 50_000,
        ..TickInfo::default()
    };
    let mut tick = |task: &mut LoopTask<SimulatedPlant>, overran: bool, consecutive: u64| {
        info.index += 1;
        info.ticks += 1;
        info.overran = overran;
        info.consecutive_overruns = consecutive;
        task.tick(&info)
    };
    // Warm up (first-use paths), then prepare every command before measuring.
    for _ in 0..100 {
        tick(&mut task, false, 0);
    }
    while trx.pop().is_some() {}
    let step = Box::new(Waveform::Constant(5e-6));
    let step2 = Box::new(Waveform::Constant(8e-6));
    let volts = Box::new(Waveform::Constant(10.0));
    let commands = vec![
        RtCommand::Engine(Command::SetVoltage {
            channel: 0,
            wave: volts,
        }),
        RtCommand::Engine(Command::SetMode {
            channel: Some(1),
            mode: Mode::Control,
        }),
        RtCommand::Engine(Command::SetReference {
            channel: 1,
            wave: step,
        }),
        RtCommand::Engine(Command::SetReference {
            channel: 1,
            wave: step2,
        }),
        RtCommand::SimContact {
            channel: 1,
            contact: Some(SimContact {
                y_c_m: 6e-6,
                k_env_n_per_m: 2000.0,
            }),
        },
        RtCommand::Engine(Command::ResetChargeAmp { channel: None }),
        RtCommand::SimContact {
            channel: 1,
            contact: None,
        },
        // A live fault table (5 bridged read errors from now), then a short compute delay,
        // both ended again.
        RtCommand::SimFaults {
            channel: 0,
            faults: FaultInjection {
                adc_read_error: Some(FaultWindow::ticks(0, 5)),
                ..FaultInjection::default()
            },
            from_now: true,
        },
        RtCommand::DebugDelay { us: 2 },
        RtCommand::DebugDelay { us: 0 },
        RtCommand::SimFaults {
            channel: 0,
            faults: FaultInjection::default(),
            from_now: false,
        },
    ];
    for c in commands {
        assert!(ctx.send(c).is_ok());
    }
    let mut popped = 0u64;
    let mut dropped = 0u64;
    let region = Region::new(GLOBAL);
    for k in 0..20_000u64 {
        assert_eq!(tick(&mut task, false, 0), TickControl::Continue);
        // The logger keeps up half of the time: the ring fills and the drop path runs.
        if (k / 2_000) % 2 == 0 {
            while let Some(f) = trx.pop() {
                popped += 1;
                dropped += u64::from(f.dropped);
            }
        }
    }
    // Six overruns in a row: the limit (5) trips the fault, the outputs ramp to 0 V.
    for c in 1..=6 {
        tick(&mut task, true, c);
    }
    for _ in 0..2_000 {
        tick(&mut task, false, 0);
    }
    let faulted = task.engine().mode(0) == Mode::Fault && task.engine().mode(1) == Mode::Fault;
    let stats = region.change();
    assert_eq!(
        (stats.allocations, stats.deallocations, stats.reallocations),
        (0, 0, 0),
        "the tick allocated: {stats:?}"
    );
    assert!(faulted, "the overrun limit did not fault the loop");
    assert_eq!(
        shared.fault_cause(),
        selfsense_daemon::task::FaultCause::Overruns
    );
    assert!(
        popped > 0 && dropped > 0,
        "popped {popped}, dropped {dropped}"
    );
    // The replaced waveforms came back to be freed here (the initial constant of each
    // channel's voltage and reference, and the first step).
    let mut garbage = 0;
    while grx.try_recv().is_some() {
        garbage += 1;
    }
    assert_eq!(garbage, 3);
    // Shutdown: the loop stops by itself once every output is at 0 V.
    assert!(ctx.send(RtCommand::Engine(Command::ClearFault)).is_ok());
    assert!(ctx.send(RtCommand::Shutdown).is_ok());
    let mut stopped = false;
    for _ in 0..20_000 {
        if tick(&mut task, false, 0) == TickControl::Stop {
            stopped = true;
            break;
        }
    }
    assert!(stopped && task.engine().outputs_at_zero());
}
