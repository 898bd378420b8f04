//! The decision loop on a Cortex-M4F: firmware-core's controller and the
//! shipped model in flash, fed the recorded parity trace. Under QEMU with
//! `-icount shift=0` (one instruction per virtual nanosecond) it measures,
//! with SysTick, the instructions of a `Controller::step` and of a Q-network
//! forward, and the peak stack by painting it; it prints one `key: value`
//! line per figure for `sim-host device-report`.
//!
//! These are instructions, not cycles: QEMU models no pipeline, no flash wait
//! states.

#![cfg_attr(target_os = "none", no_std, no_main)]

#[path = "../trace.rs"]
#[allow(dead_code)]
mod trace;

#[allow(dead_code)] // the decisions are the parity check's, not the loop's
mod recorded {
    include!(concat!(env!("OUT_DIR"), "/trace.rs"));
}

use firmware_core::controller::Controller;

/// The shipped model, linked into flash.
static MODEL: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../models/tfddqn.tfdq"
));

/// One pass of the decision loop over the trace; returns a checksum of the
/// decisions so none is optimised away.
fn decision_loop(controller: &mut Controller<'_>) -> u32 {
    controller.reset(0);
    let mut sum = 0u32;
    trace::replay(controller, &recorded::TRACE_OBSERVATIONS, |_, words| {
        sum = words.iter().fold(sum, |s, w| s.rotate_left(5) ^ w);
    });
    sum
}

#[cfg(target_os = "none")]
mod target {
    use super::{decision_loop, recorded, trace, MODEL};
    use core::arch::asm;
    use cortex_m::peripheral::{syst::SystClkSource, Peripherals, SYST};
    use cortex_m_rt::entry;
    use cortex_m_semihosting::{debug, hprintln};
    use firmware_core::controller::Controller;
    use firmware_core::qnet::Arena;

    /// Passes over the trace per measurement.
    const PASSES: usize = 2;
    /// SysTick counts down over 24 bits.
    const SYST_MASK: u32 = 0x00FF_FFFF;
    /// Iterations of the calibration loop (two instructions each).
    const CALIBRATION_ITERATIONS: u32 = 1_000_000;
    /// The pattern the free stack is painted with.
    const PAINT: u32 = 0xC0FF_EE55;

    extern "C" {
        /// End of the statics (cortex-m-rt): the stack may grow down to here.
        static mut __sheap: u32;
        /// Initial stack pointer (cortex-m-rt): the top of RAM.
        static _stack_start: u32;
    }

    /// Ticks `f` takes (it must take fewer than 2^24).
    fn ticks(syst: &mut SYST, f: impl FnOnce()) -> u32 {
        syst.clear_current();
        let start = SYST::get_current();
        f();
        let end = SYST::get_current();
        start.wrapping_sub(end) & SYST_MASK
    }

    /// Paints the free stack below the current frame.
    fn paint() -> (usize, usize) {
        let bottom = core::ptr::addr_of_mut!(__sheap) as usize;
        let sp = cortex_m::register::msp::read() as usize;
        let top = sp - 256;
        let mut p = bottom;
        while p < top {
            // SAFETY: [bottom, top) is RAM below the live stack and above the statics.
            unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
            p += 4;
        }
        (bottom, top)
    }

    /// The lowest painted word overwritten since `paint`.
    fn lowest_used((bottom, top): (usize, usize)) -> usize {
        let mut p = bottom;
        // SAFETY: the same RAM `paint` wrote.
        while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
            p += 4;
        }
        p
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
        p.SYST.enable_counter();

        let syst = &mut p.SYST;
        let calibration = ticks(syst, || {
            let mut n = CALIBRATION_ITERATIONS;
            // SAFETY: a register countdown, no memory touched.
            unsafe { asm!("1:", "subs {0}, {0}, #1", "bne 1b", inout(reg) n) };
            let _ = n;
        });
        hprintln!("calibration_instructions: {}", 2 * CALIBRATION_ITERATIONS);
        hprintln!("calibration_ticks: {}", calibration);
        hprintln!("empty_ticks: {}", ticks(syst, || {}));

        let stack_top = core::ptr::addr_of!(_stack_start) as usize;
        let loop_frame = cortex_m::register::msp::read() as usize;
        let painted = paint();
        let Some(config) = trace::config() else {
            return false;
        };
        let Ok(mut controller) = Controller::new(MODEL, &config, trace::obstacles()) else {
            hprintln!("error: the model does not load");
            return false;
        };
        let mut checksum = 0;
        let mut step_ticks = 0u64;
        let steps = recorded::TRACE_OBSERVATIONS.len();
        for _ in 0..PASSES {
            for (i, o) in recorded::TRACE_OBSERVATIONS.iter().enumerate() {
                if i == 0 {
                    controller.reset(0);
                }
                let observation = trace::observation(o);
                step_ticks += u64::from(ticks(syst, || {
                    let d = controller.step(i as u64 * trace::STEP_MS, &observation);
                    checksum ^= trace::words(&d)[6];
                }));
            }
        }
        checksum ^= decision_loop(&mut controller);
        let lowest = lowest_used(painted);
        hprintln!("steps: {}", steps * PASSES);
        hprintln!("step_ticks: {}", step_ticks);
        hprintln!("stack_peak_bytes: {}", stack_top - lowest);
        hprintln!(
            "stack_below_loop_bytes: {}",
            loop_frame.saturating_sub(lowest)
        );

        checksum ^= time_forwards(syst, &controller);
        hprintln!("checksum: {:#010x}", checksum);
        hprintln!(
            "controller_bytes: {}",
            core::mem::size_of::<Controller<'static>>()
        );
        true
    }

    /// Times Q-network forwards alone (its own arena lives in this frame, so
    /// it is not counted in the decision loop's stack).
    #[inline(never)]
    fn time_forwards(syst: &mut SYST, controller: &Controller<'_>) -> u32 {
        let net = controller.net();
        let mut arena = Arena::new();
        let input = [0.25f32; firmware_core::observe::OBSERVATION_LEN];
        let forwards = 20u32;
        let mut forward_ticks = 0u64;
        let mut checksum = 0;
        for _ in 0..forwards {
            forward_ticks += u64::from(ticks(syst, || {
                let q = net.forward(&input, &mut arena);
                checksum ^= q[0].to_bits();
            }));
        }
        hprintln!("forwards: {}", forwards);
        hprintln!("forward_ticks: {}", forward_ticks);
        checksum
    }

    #[panic_handler]
    fn panic(info: &core::panic::PanicInfo) -> ! {
        hprintln!("panic on target: {}", info);
        debug::exit(debug::EXIT_FAILURE);
        #[allow(clippy::empty_loop)]
        loop {}
    }
}

/// On the host the loop runs once, a check that it builds and decides.
#[cfg(not(target_os = "none"))]
fn main() {
    let config = trace::config();
    let controller = config.and_then(|c| Controller::new(MODEL, &c, trace::obstacles()).ok());
    match controller {
        Some(mut c) => println!("decision-loop checksum {:#010x}", decision_loop(&mut c)),
        None => println!("the model does not load"),
    }
}
