//! The decision loop on a Cortex-M4F: firmware-core's controller and the
//! shipped model in flash, fed the recorded parity trace. Under QEMU with
//! `-icount shift=0` (one instruction per virtual nanosecond) it measures,
//! with SysTick, the instructions of a `Controller::step`, of loading the
//! model (with its self-tests), and of a Q-network forward, whole and stage
//! by stage, and the peak stack by painting it; it prints one `key: value`
//! line per figure for `sim-host device-report`. The `Controller` and its
//! workspace are statics, as in a firmware.
//!
//! These are instructions, not cycles: QEMU models no pipeline, no flash wait
//! states.

#![cfg_attr(target_os = "none", no_std, no_main)]

#[path = "../trace.rs"]
#[allow(dead_code)]
mod trace;

#[cfg(target_os = "none")]
#[path = "../stack.rs"]
mod stack;

#[cfg(all(target_os = "none", feature = "panic-proof"))]
#[path = "../panic_proof.rs"]
mod panic_proof;

#[allow(dead_code)] // the decisions are the parity check's, not the loop's
mod recorded {
    include!(concat!(env!("OUT_DIR"), "/trace.rs"));
}

use firmware_core::controller::Controller;

#[path = "../model_file.rs"]
mod model_file;
use model_file::MODEL;

/// One pass of the decision loop over the trace; returns a checksum of the
/// decisions so none is optimised away.
fn decision_loop<W: core::borrow::BorrowMut<firmware_core::workspace::Workspace>>(
    controller: &mut Controller<'_, W>,
) -> u32 {
    controller.reset(0);
    let mut sum = 0u32;
    trace::replay(controller, &recorded::TRACE_OBSERVATIONS, |_, words| {
        sum = words.iter().fold(sum, |s, w| s.rotate_left(5) ^ w);
    });
    sum
}

#[cfg(target_os = "none")]
mod target {
    use super::{decision_loop, model_file, recorded, stack, trace, MODEL};
    use core::arch::asm;
    use core::mem::MaybeUninit;
    use core::sync::atomic::{AtomicU32, Ordering};
    use cortex_m::peripheral::{syst::SystClkSource, Peripherals, SYST};
    use cortex_m_rt::{entry, exception};
    use cortex_m_semihosting::debug;
    use firmware_core::controller::Controller;
    use firmware_core::qnet::{Probe, Stage};
    use firmware_core::workspace::Workspace;

    /// One `key: value` line on the semihosting console; nothing in the
    /// panic-proof build, which must not link the formatting machinery
    /// (its own panic paths would fail the proof).
    macro_rules! report {
        ($fmt:literal $(, $arg:expr)* $(,)?) => {
            #[cfg(not(feature = "panic-proof"))]
            cortex_m_semihosting::hprintln!($fmt $(, $arg)*);
            #[cfg(feature = "panic-proof")]
            {
                $(let _ = &$arg;)*
            }
        };
    }

    /// Passes over the trace per measurement.
    const PASSES: usize = 2;
    /// Forwards timed stage by stage.
    const FORWARDS: u32 = 20;
    /// SysTick counts down over 24 bits.
    const SYST_MASK: u32 = 0x00FF_FFFF;
    /// Iterations of the calibration loop (two instructions each).
    const CALIBRATION_ITERATIONS: u32 = 1_000_000;

    /// The controller and its workspace live in statics, as in a firmware.
    static mut WORKSPACE: Workspace = Workspace::new();
    static mut CONTROLLER: MaybeUninit<Controller<'static, &'static mut Workspace>> =
        MaybeUninit::uninit();

    /// Ticks `f` takes (it must take fewer than 2^24).
    fn ticks(f: impl FnOnce()) -> u32 {
        let start = SYST::get_current();
        f();
        let end = SYST::get_current();
        start.wrapping_sub(end) & SYST_MASK
    }

    /// SysTick wraps since [`long_ticks`] started counting.
    static WRAPS: AtomicU32 = AtomicU32::new(0);

    #[exception]
    fn SysTick() {
        WRAPS.fetch_add(1, Ordering::Relaxed);
    }

    /// Ticks `f` takes, however many: SysTick's interrupt counts its wraps
    /// (the interrupt's own instructions are counted too, a few dozen per
    /// 2^24 ticks). The counter starts cleared: 0 until the next tick
    /// reloads it, which raises no interrupt, so 0 counts as a full period.
    fn long_ticks(syst: &mut SYST, f: impl FnOnce()) -> u64 {
        syst.clear_current();
        WRAPS.store(0, Ordering::Relaxed);
        syst.enable_interrupt();
        let start = SYST::get_current();
        f();
        let end = SYST::get_current();
        syst.disable_interrupt();
        let period = u64::from(SYST_MASK) + 1;
        let start = if start == 0 { period } else { u64::from(start) };
        u64::from(WRAPS.load(Ordering::Relaxed)) * period + start - u64::from(end)
    }

    #[entry]
    fn main() -> ! {
        let ok = run();
        debug::exit(if ok {
            debug::EXIT_SUCCESS
        } else {
            debug::EXIT_FAILURE
        });
        #[allow(clippy::empty_loop)]
        loop {}
    }

    fn run() -> bool {
        let Some(mut p) = Peripherals::take() else {
            return false;
        };
        p.SYST.set_clock_source(SystClkSource::Core);
        p.SYST.set_reload(SYST_MASK);
        p.SYST.clear_current();
        p.SYST.enable_counter();

        let calibration = ticks(|| {
            let mut n = CALIBRATION_ITERATIONS;
            // SAFETY: a register countdown, no memory touched.
            unsafe { asm!("1:", "subs {0}, {0}, #1", "bne 1b", inout(reg) n) };
            let _ = n;
        });
        report!("calibration_instructions: {}", 2 * CALIBRATION_ITERATIONS);
        report!("calibration_ticks: {}", calibration);
        report!("empty_ticks: {}", ticks(|| {}));

        // An image built with a model key verifies the model's signature
        // first (one long measurement: SysTick's wraps are counted).
        // The peak stack is measured phase by phase (each painted afresh,
        // the printing between phases outside them).
        let painted = stack::paint();
        let mut verdict = Ok(false);
        let verify = long_ticks(&mut p.SYST, || verdict = model_file::check_signature());
        let verify_peak = painted.peak_bytes();
        match verdict {
            Ok(true) => {
                report!("verify_ticks: {}", verify);
            }
            Ok(false) => {}
            Err(e) => {
                report!("error: the model is refused: {}", e);
                return false;
            }
        }

        let Some(config) = trace::config() else {
            return false;
        };
        // SAFETY: `run` is called once, before anything else could reach the
        // statics (no interrupt uses them): these are their only references.
        let (workspace, slot) = (&raw mut WORKSPACE, &raw mut CONTROLLER);
        let (workspace, slot) = unsafe { (&mut *workspace, &mut *slot) };
        let mut load = 0;
        let painted = stack::paint();
        let loaded = ticks(|| {
            let obstacles = trace::obstacles();
            load = match Controller::init_in(slot, MODEL, &config, obstacles, workspace) {
                Ok(_) => 1,
                Err(_) => 0,
            }
        });
        let load_peak = painted.peak_bytes();
        if load == 0 {
            report!("error: the model does not load");
            return false;
        }
        // SAFETY: written just above.
        let controller = unsafe { slot.assume_init_mut() };
        report!("load_ticks: {}", loaded);

        let mut checksum = 0;
        let mut step_ticks = 0u64;
        let mut step_ticks_max = 0u32;
        let (mut recovery_steps, mut recovery_ticks) = (0u64, 0u64);
        // The costliest of the trace's plans, timed again alone.
        let mut trace_plan = (0u32, 0usize);
        let steps = recorded::TRACE_OBSERVATIONS.len();
        let painted = stack::paint();
        for _ in 0..PASSES {
            controller.set_roads(None);
            controller.reset(0);
            for (i, o) in recorded::TRACE_OBSERVATIONS.iter().enumerate() {
                if i == trace::ROADS_FROM_STEP {
                    controller.set_roads(trace::roads());
                }
                let observation = trace::observation(o);
                let mut recovering = false;
                let t = ticks(|| {
                    let d = controller.step(i as u64 * trace::STEP_MS, &observation);
                    checksum ^= trace::words(&d)[6];
                    recovering = d.recovering;
                });
                step_ticks += u64::from(t);
                step_ticks_max = step_ticks_max.max(t);
                if recovering {
                    recovery_steps += 1;
                    recovery_ticks += u64::from(t);
                    let plan = time_trace_plan(controller, &observation);
                    if plan > trace_plan.0 {
                        trace_plan = (plan, controller.belief().states().len());
                    }
                }
            }
        }
        checksum ^= decision_loop(controller);
        let decide_peak = painted.peak_bytes();
        report!("steps: {}", steps * PASSES);
        report!("step_ticks: {}", step_ticks);
        report!("step_ticks_max: {}", step_ticks_max);
        report!("recovery_steps: {}", recovery_steps);
        report!("recovery_step_ticks: {}", recovery_ticks);
        let painted = stack::paint();
        checksum ^= time_forwards(controller);
        let forward_peak = painted.peak_bytes();
        let painted = stack::paint();
        checksum ^= time_full_plan(controller.net_and_workspace().1, trace_plan);
        let plan_peak = painted.peak_bytes();
        report!("stack_peak_verify_bytes: {}", verify_peak);
        report!("stack_peak_load_bytes: {}", load_peak);
        report!("stack_peak_decide_bytes: {}", decide_peak);
        report!("stack_peak_forward_bytes: {}", forward_peak);
        report!("stack_peak_plan_bytes: {}", plan_peak);
        let phases = [verify_peak, load_peak, decide_peak, forward_peak, plan_peak];
        report!(
            "stack_peak_bytes: {}",
            phases.iter().max().copied().unwrap_or(0)
        );
        report!("checksum: {:#010x}", checksum);
        report!(
            "controller_bytes: {}",
            core::mem::size_of::<Controller<'static, &'static mut Workspace>>()
        );
        report!("workspace_bytes: {}", core::mem::size_of::<Workspace>());
        true
    }

    /// Ticks per stage of a forward pass, summed.
    struct StageTimer {
        last: u32,
        ticks: [u64; STAGES],
    }

    /// Stages of a forward: input grid, conv 0–2, scalars, fc1, fc2.
    const STAGES: usize = 7;
    const STAGE_NAMES: [&str; STAGES] = [
        "input_grid",
        "conv0",
        "conv1",
        "conv2",
        "scalars",
        "fc1",
        "fc2",
    ];

    impl Probe for StageTimer {
        fn stage(&mut self, stage: Stage, _: &[u32]) {
            let now = SYST::get_current();
            let i = match stage {
                Stage::InputGrid => 0,
                Stage::Conv(c) => 1 + usize::from(c),
                Stage::Scalars => 4,
                Stage::Fc1 => 5,
                Stage::Fc2 => 6,
            };
            if let Some(t) = self.ticks.get_mut(i) {
                *t += u64::from(self.last.wrapping_sub(now) & SYST_MASK);
            }
            self.last = SYST::get_current();
        }
    }

    /// Times the costliest recovery plan of two beliefs, from every
    /// altitude level: the fullest there is, every junction's every way out
    /// (80 states on the trace's roads), and one gathered right under the
    /// UAV (a target seen at a junction, its speed unknown, four steps on:
    /// the look-ahead keeps its most probable states, in the footprints of
    /// most places it scores). The trace's own plans run on the beliefs a
    /// lost target leaves.
    /// The plan of the step just taken, from the belief it left and the
    /// UAV's place at that step.
    #[inline(never)]
    fn time_trace_plan(
        controller: &mut Controller<'static, &'static mut Workspace>,
        observation: &firmware_core::controller::Observation,
    ) -> u32 {
        use firmware_core::action::UavState;
        let Some(config) = trace::config() else {
            return 0;
        };
        let [x, y, z] = observation.uav;
        let level = config.levels().nearest_level(z);
        let Ok(uav) = UavState::new(x, y, level, config.levels()) else {
            return 0;
        };
        ticks(|| {
            let _ = controller.plan_scores(&uav);
        })
    }

    /// Also counts `trace`, the costliest of the trace's own plans (ticks,
    /// states).
    #[inline(never)]
    fn time_full_plan(workspace: &mut Workspace, trace: (u32, usize)) -> u32 {
        use firmware_core::action::UavState;
        use firmware_core::belief::RoadBelief;
        use firmware_core::geometry::{TargetPosition, UavPosition};
        let (Some(config), Some(roads)) = (trace::config(), trace::roads()) else {
            return 0;
        };
        let Some(scratch) = workspace.plan() else {
            return 0;
        };
        let levels = config.levels();
        let obstacles = trace::obstacles();
        let unknown = roads.motion(None);
        let far = UavPosition::saturating(firmware_core::geometry::Vec2::new(0.0, 0.0), 1.0);
        let mut checksum = 0;
        let mut worst = trace;
        // One belief at a time, in place: the harness's stack stays the
        // controller's.
        let mut belief = RoadBelief::new();
        for gathered in [false, true] {
            let motion = if gathered {
                if let Ok(p) = TargetPosition::new(50.0, 50.0) {
                    belief.start_seen_at(&roads, &p);
                }
                for _ in 0..4 {
                    belief.predict(&roads, &unknown);
                    let _ = belief.correct(&roads, None, &far, &obstacles, config.fov());
                }
                unknown
            } else {
                belief.start_anywhere(&roads);
                roads.motion(Some(4.0))
            };
            for level in 0..=levels.top() {
                let Ok(uav) = UavState::new(50.0, 50.0, level, levels) else {
                    continue;
                };
                let t = ticks(|| {
                    if let Ok(scores) = firmware_core::recovery::scores(
                        &config, &roads, &motion, &belief, &uav, &obstacles, scratch,
                    ) {
                        checksum ^= scores.iter().fold(0, |c, s| c ^ s.to_bits());
                    }
                });
                if t > worst.0 {
                    worst = (t, belief.states().len());
                }
            }
        }
        report!("full_plan_states: {}", worst.1);
        report!("full_plan_ticks: {}", worst.0);
        checksum
    }

    /// Times Q-network forwards in the controller's own arena, whole and
    /// stage by stage, on a recorded observation.
    #[inline(never)]
    fn time_forwards(controller: &mut Controller<'static, &'static mut Workspace>) -> u32 {
        let (net, workspace) = controller.net_and_workspace();
        let Some(arena) = workspace.network() else {
            return 0;
        };
        // The input is written into the arena before each pass, outside
        // the timing, as the controller's encoding writes it there.
        let model = net.model();
        let mut checksum = 0;
        let mut forward_ticks = 0u64;
        for _ in 0..FORWARDS {
            if model.self_test(0, arena.input_mut()).is_none() {
                return 0;
            }
            forward_ticks += u64::from(ticks(|| {
                let q = net.run(arena);
                checksum ^= q[0].to_bits();
            }));
        }
        let mut timer = StageTimer {
            last: 0,
            ticks: [0; STAGES],
        };
        for _ in 0..FORWARDS {
            if model.self_test(0, arena.input_mut()).is_none() {
                return 0;
            }
            timer.last = SYST::get_current();
            let q = net.run_probed(arena, &mut timer);
            checksum ^= q[1].to_bits();
        }
        report!("forwards: {}", FORWARDS);
        report!("forward_ticks: {}", forward_ticks);
        for (name, t) in STAGE_NAMES.iter().zip(timer.ticks) {
            report!("stage_ticks_{}: {}", name, t);
        }
        checksum
    }

    #[cfg(not(feature = "panic-proof"))]
    #[panic_handler]
    fn panic(info: &core::panic::PanicInfo) -> ! {
        report!("panic on target: {}", info);
        debug::exit(debug::EXIT_FAILURE);
        #[allow(clippy::empty_loop)]
        loop {}
    }
}

/// On the host the loop runs once, a check that it builds and decides.
#[cfg(not(target_os = "none"))]
fn main() {
    if let Err(e) = model_file::check_signature() {
        println!("the model is refused: {e}");
        return;
    }
    let config = trace::config();
    let controller = config.and_then(|c| Controller::new(MODEL, &c, trace::obstacles()).ok());
    match controller {
        Some(mut c) => println!("decision-loop checksum {:#010x}", decision_loop(&mut c)),
        None => println!("the model does not load"),
    }
}
