//! The companion image: firmware-core's controller with the shipped model
//! and a mission in flash, mavlink-bridge's no_std [`Companion`] session,
//! and a register-level driver for the STM32F405's USART1 — a companion
//! MCU that flies a vehicle over a serial MAVLink link.
//!
//! Under QEMU (`netduinoplus2`, `-icount shift=0`) USART1 is the first
//! `-serial` chardev; `sim-host fly --pil` connects it to the SITL vehicle.
//! Every step boundary is reported as a `DecisionRecord` (two
//! `MEMORY_VECT`), with the instructions the decision took. At the end the
//! image prints its figures on the semihosting console and exits.
//!
//! Signing: built with `TFDQ_SIGNING_KEY` (32 raw bytes), the image refuses
//! every frame that does not verify with the key (mavlink-bridge's routing
//! table and signer, the host's code) and signs everything it sends. It has
//! no wall clock, so its signing time comes from its peers
//! ([`PeerClock`]): nothing goes out until a frame from the vehicle has
//! verified, and what would have is counted (`unsent_unseeded`).
//!
//! ## The USART driver
//!
//! USART1 at 0x4001_1000 (RM0090 §30.6): `CR1 = UE | TE | RE | RXNEIE`.
//! Reception by interrupt (IRQ 37): the handler moves each byte into a
//! single-producer queue; the main loop drains it. Transmission polls
//! `TXE`. The vector table is copied to RAM with USART1's entry added
//! (VTOR), so the image needs no peripheral-access crate. On a real board,
//! also: the clock tree to 168 MHz (or change [`target::CORE_HZ`]), RCC
//! `APB2ENR.USART1EN`, PA9/PA10 in alternate function 7, and `BRR` for the
//! baud rate (0x2D9 for 115 200 Bd at an 84 MHz APB2) — QEMU ignores all
//! four, the image sets the last three.
//!
//! Time: SysTick interrupts every millisecond; `-icount shift=0` runs one
//! instruction per virtual nanosecond and (with `sleep=on`, QEMU's
//! default) lets virtual time follow the host's while the core sleeps in
//! `WFI`, so the companion's clock keeps pace with a real-time SITL.

#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(target_os = "none")]
#[path = "../stack.rs"]
mod stack;

#[cfg(all(target_os = "none", feature = "panic-proof"))]
#[path = "../panic_proof.rs"]
mod panic_proof;

#[cfg(target_os = "none")]
#[path = "../model_file.rs"]
mod model_file;

#[cfg(target_os = "none")]
mod target {
    use super::model_file::{self, MODEL};
    use core::arch::asm;
    use core::mem::MaybeUninit;
    use core::sync::atomic::{AtomicU32, Ordering};
    use cortex_m::peripheral::{syst::SystClkSource, Peripherals, SYST};
    use cortex_m_rt::{entry, exception};
    use cortex_m_semihosting::{debug, hio};
    use firmware_core::controller::Controller;
    use firmware_core::mission::Mission;
    use firmware_core::workspace::Workspace;
    use heapless::spsc::{Consumer, Producer, Queue};
    use mavlink::MavHeader;
    use mavlink_bridge::behaviour::companion::{
        Companion, CompanionConfig, CompanionError, FlightEnd, Output,
    };
    use mavlink_bridge::link::routing::Router;
    use mavlink_bridge::link::signing::{PeerClock, Signer, SigningKey};
    use mavlink_bridge::link::wire::{encode, Deframer, WireError, MAX_FRAME_LEN};
    use mavlink_bridge::MavMessage;

    /// SYSCLK of `netduinoplus2` (and of an STM32F405 with its PLL set up).
    pub const CORE_HZ: u32 = 168_000_000;
    /// SysTick ticks per millisecond.
    const TICKS_PER_MS: u32 = CORE_HZ / 1000;
    /// Bytes of reception buffered between two looks of the main loop.
    const RX_CAPACITY: usize = 2048;
    /// SysTick counts down over 24 bits.
    const SYST_MASK: u32 = 0x00FF_FFFF;
    /// Iterations of the calibration loop (two instructions each).
    const CALIBRATION_ITERATIONS: u32 = 1_000_000;
    /// USART1's registers.
    const USART1_SR: *mut u32 = 0x4001_1000 as *mut u32;
    const USART1_DR: *mut u32 = 0x4001_1004 as *mut u32;
    const USART1_BRR: *mut u32 = 0x4001_1008 as *mut u32;
    const USART1_CR1: *mut u32 = 0x4001_100C as *mut u32;
    const SR_RXNE: u32 = 1 << 5;
    const SR_TXE: u32 = 1 << 7;
    const CR1_UE: u32 = 1 << 13;
    const CR1_TE: u32 = 1 << 3;
    const CR1_RE: u32 = 1 << 2;
    const CR1_RXNEIE: u32 = 1 << 5;
    /// 115 200 Bd at an 84 MHz APB2 (mantissa 45, fraction 9).
    const BRR_115200_AT_84MHZ: u32 = 0x2D9;
    /// RCC_APB2ENR and its USART1EN bit; GPIOA's mode and AFRH registers.
    const RCC_APB2ENR: *mut u32 = 0x4002_3844 as *mut u32;
    const RCC_AHB1ENR: *mut u32 = 0x4002_3830 as *mut u32;
    const GPIOA_MODER: *mut u32 = 0x4002_0000 as *mut u32;
    const GPIOA_AFRH: *mut u32 = 0x4002_0024 as *mut u32;
    /// USART1's interrupt number and the NVIC register that enables it.
    const USART1_IRQ: usize = 37;
    const NVIC_ISER1: *mut u32 = 0xE000_E104 as *mut u32;
    /// Entries of the vector table: 16 exceptions and the device's 82 interrupts.
    const VECTORS: usize = 16 + 82;
    const SCB_VTOR: *mut u32 = 0xE000_ED08 as *mut u32;

    include!(concat!(env!("OUT_DIR"), "/signing_key.rs"));

    /// The mission, linked into flash.
    static MISSION: &[u8] = include_bytes!(env!("TFDQ_MISSION_FILE"));

    /// The vector table in RAM (512-byte aligned: VTOR's rule for 98 entries).
    #[repr(C, align(512))]
    struct VectorTable([u32; VECTORS]);
    static mut RAM_VECTORS: VectorTable = VectorTable([0; VECTORS]);

    static mut WORKSPACE: Workspace = Workspace::new();
    static mut CONTROLLER: MaybeUninit<Controller<'static, &'static mut Workspace>> =
        MaybeUninit::uninit();
    static mut RX: Queue<u8, RX_CAPACITY> = Queue::new();
    static mut RX_PRODUCER: Option<Producer<'static, u8>> = None;
    /// Milliseconds since boot (SysTick) and bytes the queue had no room for.
    static MILLIS: AtomicU32 = AtomicU32::new(0);
    static RX_DROPPED: AtomicU32 = AtomicU32::new(0);

    #[exception]
    fn SysTick() {
        MILLIS.fetch_add(1, Ordering::Relaxed);
    }

    /// USART1: one byte per interrupt (the data register holds one).
    extern "C" fn usart1() {
        // SAFETY: MMIO reads of USART1; reading DR clears RXNE.
        let byte = unsafe {
            let sr = core::ptr::read_volatile(USART1_SR);
            if sr & SR_RXNE == 0 {
                return;
            }
            core::ptr::read_volatile(USART1_DR) as u8
        };
        // SAFETY: the producer is set before the interrupt is enabled and
        // only this handler touches it.
        let producer = unsafe { &mut *core::ptr::addr_of_mut!(RX_PRODUCER) };
        if producer.as_mut().is_none_or(|p| p.enqueue(byte).is_err()) {
            RX_DROPPED.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// SysTick ticks since boot (the millisecond count and the counter).
    fn now_ticks() -> u64 {
        let reload = u64::from(TICKS_PER_MS);
        let mut last = 0;
        // Bounded: a millisecond boundary passes at most once in two tries.
        for _ in 0..3 {
            let ms = MILLIS.load(Ordering::Relaxed);
            let current = SYST::get_current();
            if MILLIS.load(Ordering::Relaxed) == ms {
                return u64::from(ms) * reload + (reload - 1 - u64::from(current));
            }
            last = u64::from(ms) * reload;
        }
        last
    }

    fn now_ms() -> u64 {
        u64::from(MILLIS.load(Ordering::Relaxed))
    }

    fn write_byte(b: u8) {
        // SAFETY: MMIO of USART1. QEMU's TXE is always set; a real USART
        // sets it within one character time, so the wait is bounded.
        unsafe {
            for _ in 0..100_000 {
                if core::ptr::read_volatile(USART1_SR) & SR_TXE != 0 {
                    break;
                }
            }
            core::ptr::write_volatile(USART1_DR, u32::from(b));
        }
    }

    /// Moves the vector table to RAM and adds USART1's entry.
    fn install_vectors() {
        // SAFETY: called once before interrupts are enabled; the flash table
        // at VTOR holds the 16 exception entries cortex-m-rt built.
        unsafe {
            let table = &mut *core::ptr::addr_of_mut!(RAM_VECTORS);
            let flash = core::ptr::read_volatile(SCB_VTOR) as *const u32;
            for (i, slot) in table.0.iter_mut().enumerate().take(16) {
                *slot = core::ptr::read_volatile(flash.add(i));
            }
            let default = table.0.get(3).copied().unwrap_or(0);
            for slot in table.0.iter_mut().skip(16) {
                *slot = default;
            }
            if let Some(slot) = table.0.get_mut(16 + USART1_IRQ) {
                *slot = usart1 as *const () as usize as u32;
            }
            core::ptr::write_volatile(SCB_VTOR, table.0.as_ptr() as u32);
            asm!("dsb", "isb");
        }
    }

    fn start_usart() {
        // SAFETY: MMIO of RCC, GPIOA, USART1 and the NVIC, once at boot.
        unsafe {
            let set = |r: *mut u32, bits: u32| {
                core::ptr::write_volatile(r, core::ptr::read_volatile(r) | bits)
            };
            set(RCC_AHB1ENR, 1); // GPIOA
            set(RCC_APB2ENR, 1 << 4); // USART1
                                      // PA9, PA10: alternate function 7 (USART1 TX, RX).
            set(GPIOA_MODER, (0b10 << 18) | (0b10 << 20));
            set(GPIOA_AFRH, (7 << 4) | (7 << 8));
            core::ptr::write_volatile(USART1_BRR, BRR_115200_AT_84MHZ);
            core::ptr::write_volatile(USART1_CR1, CR1_UE | CR1_TE | CR1_RE | CR1_RXNEIE);
            core::ptr::write_volatile(NVIC_ISER1, 1 << (USART1_IRQ - 32));
        }
    }

    #[entry]
    fn main() -> ! {
        let completed = run();
        debug::exit(if completed {
            debug::EXIT_SUCCESS
        } else {
            debug::EXIT_FAILURE
        });
        #[allow(clippy::empty_loop)]
        loop {}
    }

    fn run() -> bool {
        let painted = super::stack::paint();
        let Some(mut p) = Peripherals::take() else {
            return false;
        };
        install_vectors();
        // SAFETY: once, before the interrupt that uses the producer is enabled.
        let mut rx: Consumer<'static, u8> = unsafe {
            let (producer, consumer) = (*core::ptr::addr_of_mut!(RX)).split();
            *core::ptr::addr_of_mut!(RX_PRODUCER) = Some(producer);
            consumer
        };
        // Instructions per tick, from a loop of known length, timed on the
        // free-running counter before the millisecond interrupt starts.
        p.SYST.set_clock_source(SystClkSource::Core);
        p.SYST.set_reload(SYST_MASK);
        p.SYST.clear_current();
        p.SYST.enable_counter();
        let before = SYST::get_current();
        let mut n = CALIBRATION_ITERATIONS;
        // SAFETY: a register countdown, no memory touched.
        unsafe { asm!("1:", "subs {0}, {0}, #1", "bne 1b", inout(reg) n) };
        let _ = n;
        let calibration_ticks =
            u64::from(before.wrapping_sub(SYST::get_current()) & SYST_MASK).max(1);
        let milli_instructions_per_tick =
            u64::from(2 * CALIBRATION_ITERATIONS) * 1000 / calibration_ticks;
        p.SYST.disable_counter();
        p.SYST.set_reload(TICKS_PER_MS - 1);
        p.SYST.clear_current();
        p.SYST.enable_counter();
        p.SYST.enable_interrupt();

        let mission = match Mission::decode(MISSION) {
            Ok(m) => m,
            Err(e) => {
                let _ = e;
                text("error", "the mission does not decode");
                return false;
            }
        };
        // SAFETY: `run` is called once; these are the statics' only references.
        let (workspace, slot) = (&raw mut WORKSPACE, &raw mut CONTROLLER);
        // SAFETY: as above.
        let (workspace, slot) = unsafe { (&mut *workspace, &mut *slot) };
        if model_file::check_signature().is_err() {
            text("error", "the model is not signed by this image's model key");
            return false;
        }
        // Built where it lives, not on the stack and copied.
        let controller = match Controller::init_in(
            slot,
            MODEL,
            &mission.config,
            mission.obstacles.clone(),
            workspace,
        ) {
            Ok(c) => c,
            Err(e) => {
                let _ = e;
                text("error", "the model does not load");
                return false;
            }
        };
        controller.set_roads(mission.roads);
        controller.reset(mission.exploration_seed);
        start_usart();

        let config = CompanionConfig::default();
        let mut companion =
            Companion::new(config, mission.steps, mission.start_altitude_m, now_ms());
        let mut deframer = Deframer::new();
        // A point-to-point wire: one peer, no addresses.
        let mut router = Router::<()>::new((config.system_id, config.component_id));
        if let Some(key) = SIGNING_KEY {
            router.set_signer(Signer::new(SigningKey::new(key), 0));
        }
        let mut peer_clock = PeerClock::new();
        let mut last_unparsable = 0u32;
        let mut tx = Transmitter::default();
        let (mut busy_ticks, mut decision_ticks, mut decisions) = (0u64, 0u64, 0u64);
        let mut max_decision_ticks = 0u64;
        let to_instructions = |ticks: u64| ticks * milli_instructions_per_tick / 1000;
        let end = loop {
            let woke = now_ticks();
            while let Some(b) = rx.dequeue() {
                deframer.feed(b);
                // Bounded: each turn takes a frame's bytes out of the
                // deframer's fixed buffer, or stops.
                for _ in 0..MAX_FRAME_LEN {
                    let next = deframer.next_admitted(&mut |h, raw| router.admit(h, raw, ()));
                    match next {
                        None => break,
                        Some(Ok(f)) if router.deliver(&f) => {
                            if let Some(signer) = router.signer() {
                                peer_clock.verified(signer, now_ms());
                            }
                            companion.on_frame(&f, now_ms());
                        }
                        Some(Err(WireError::Unparsable { message_id })) => {
                            last_unparsable = message_id
                        }
                        Some(_) => {}
                    }
                }
            }
            let mut pilot = |t: u64, o: &_| {
                let start = now_ticks();
                let d = controller.step(t, o);
                let ticks = now_ticks().saturating_sub(start);
                decision_ticks += ticks;
                max_decision_ticks = max_decision_ticks.max(ticks);
                decisions += 1;
                (d, u32::try_from(to_instructions(ticks)).unwrap_or(u32::MAX))
            };
            // A boundary's record goes on the link as two MEMORY_VECT.
            let stamp = peer_clock.now(now_ms());
            companion.poll(now_ms(), &mut pilot, &mut |o| match o {
                Output::Send(m) => tx.send(m, &config, &mut router, stamp),
                Output::Record(r) => {
                    for m in &r.messages() {
                        tx.send(m, &config, &mut router, stamp);
                    }
                }
            });
            busy_ticks += now_ticks().saturating_sub(woke);
            if let Some(end) = companion.end() {
                break end;
            }
            // Sleep until an interrupt; the check and the WFI are atomic.
            cortex_m::interrupt::free(|_| {
                if rx.is_empty() {
                    cortex_m::asm::wfi();
                }
            });
        };
        let stack_peak = painted.peak_bytes();
        let wire = deframer.stats();
        text("end", end_name(&end));
        number("decisions", decisions);
        number("setpoints", u64::from(companion.setpoints_sent()));
        number("milli_instructions_per_tick", milli_instructions_per_tick);
        number("decision_instructions", to_instructions(decision_ticks));
        number(
            "max_decision_instructions",
            to_instructions(max_decision_ticks),
        );
        number("busy_instructions", to_instructions(busy_ticks));
        number("elapsed_ms", now_ms());
        number("frames", wire.frames);
        number("frames_dropped", wire.dropped());
        number("frames_not_read", wire.not_read);
        number("frames_bad_crc", wire.bad_crc);
        number("frames_unparsable", wire.unparsable);
        number("frames_malformed", wire.malformed);
        number("last_unparsable_id", u64::from(last_unparsable));
        number("rx_dropped", u64::from(RX_DROPPED.load(Ordering::Relaxed)));
        let refused = router.stats();
        number("frames_unsigned", refused.unsigned);
        number("frames_bad_signature", refused.bad_signature);
        number("frames_replayed", refused.replayed);
        number("frames_spoofed", refused.spoofed);
        number("unsent_unseeded", tx.unsent_unseeded);
        number("signed", u64::from(SIGNING_KEY.is_some()));
        number("stack_peak_bytes", stack_peak as u64);
        matches!(end, FlightEnd::Completed { .. })
    }

    /// Frames out on USART1: our sequence, signed when the router has a key.
    #[derive(Default)]
    struct Transmitter {
        sequence: u8,
        /// Frames not sent because no peer frame had verified yet.
        unsent_unseeded: u64,
    }

    impl Transmitter {
        /// Sends `m` as us; `stamp` is the signing time ([`PeerClock`]).
        fn send(
            &mut self,
            m: &MavMessage,
            config: &CompanionConfig,
            router: &mut Router<()>,
            stamp: Option<u64>,
        ) {
            let header = MavHeader {
                system_id: u32::from(config.system_id),
                component_id: config.component_id,
                sequence: self.sequence,
            };
            let mut frame = [0u8; MAX_FRAME_LEN];
            let n = match (router.signer_mut(), stamp) {
                (Some(signer), Some(stamp)) => signer.encode(header, m, stamp, &mut frame),
                (Some(_), None) => {
                    self.unsent_unseeded += 1;
                    return;
                }
                (None, _) => encode(header, m, &mut frame),
            };
            self.sequence = self.sequence.wrapping_add(1);
            for b in frame.iter().take(n) {
                write_byte(*b);
            }
        }
    }

    /// One `key: value` line on the semihosting console — without
    /// `core::fmt`, whose panic paths would fail the no-panic proof.
    fn text(key: &str, value: &str) {
        if let Ok(mut out) = hio::hstdout() {
            for part in [key.as_bytes(), b": ", value.as_bytes(), b"\n"] {
                let _ = out.write_all(part);
            }
        }
    }

    /// `key: n` in decimal.
    fn number(key: &str, mut n: u64) {
        let mut digits = [0u8; 20];
        let mut start = digits.len();
        for slot in digits.iter_mut().rev() {
            *slot = b'0' + (n % 10) as u8;
            start -= 1;
            n /= 10;
            if n == 0 {
                break;
            }
        }
        let value = digits.get(start..).unwrap_or_default();
        text(key, core::str::from_utf8(value).unwrap_or("?"));
    }

    /// The end as the host reads it.
    fn end_name(end: &FlightEnd) -> &'static str {
        match end {
            FlightEnd::Completed { handed_over: true } => "Completed(handed_over)",
            FlightEnd::Completed { handed_over: false } => "Completed(not_handed_over)",
            FlightEnd::Yielded { .. } => "Yielded",
            FlightEnd::Disarmed => "Disarmed",
            FlightEnd::HeartbeatLost => "HeartbeatLost",
            FlightEnd::VehicleRebooted => "VehicleRebooted",
            FlightEnd::Failed(e) => match e {
                CompanionError::NoHeartbeat => "Failed(NoHeartbeat)",
                CompanionError::HeartbeatLost => "Failed(HeartbeatLost)",
                CompanionError::NoAck(_) => "Failed(NoAck)",
                CompanionError::Refused(..) => "Failed(Refused)",
                CompanionError::NoPosition => "Failed(NoPosition)",
                CompanionError::NoOrigin => "Failed(NoOrigin)",
                CompanionError::ArmNotConfirmed => "Failed(ArmNotConfirmed)",
                CompanionError::ModeNotConfirmed { .. } => "Failed(ModeNotConfirmed)",
                CompanionError::DisarmedDuringTakeoff => "Failed(DisarmedDuringTakeoff)",
                CompanionError::ModeChangedDuringTakeoff(_) => "Failed(ModeChangedDuringTakeoff)",
                CompanionError::TakeoffTimeout { .. } => "Failed(TakeoffTimeout)",
            },
        }
    }

    #[cfg(not(feature = "panic-proof"))]
    #[panic_handler]
    fn panic(_: &core::panic::PanicInfo) -> ! {
        text("error", "panic on target");
        debug::exit(debug::EXIT_FAILURE);
        #[allow(clippy::empty_loop)]
        loop {}
    }
}

/// On the host the image has nothing to fly: `sim-host fly --pil` runs it.
#[cfg(not(target_os = "none"))]
fn main() {
    println!("the companion image runs on a Cortex-M4: see `sim-host fly --pil`");
}
