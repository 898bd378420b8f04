//! On-target checks of firmware-core on a Cortex-M4F under QEMU.
//!
//! Every case in `vectors.rs` (generated on the host by `build.rs`) is
//! evaluated again here and its output words compared with the host's. The
//! image prints each mismatch, then `N passed, N failed`, and exits through
//! semihosting with a non-zero code on any failure, which QEMU passes on:
//!
//! ```text
//! cargo run -p firmware-m4 --profile firmware --target thumbv7em-none-eabihf
//! ```
//!
//! Built for the host, the same program runs the same comparison natively, a
//! check of the harness itself.

#![cfg_attr(target_os = "none", no_std, no_main)]

mod cases;
mod trace;

use cases::{evaluate, Case, Kind};

mod vectors {
    use super::cases::{Case, Kind};
    include!(concat!(env!("OUT_DIR"), "/vectors.rs"));
    include!(concat!(env!("OUT_DIR"), "/trace.rs"));
}

const _: () = assert!(vectors::TRACE_OBSERVATIONS.len() == trace::TRACE_STEPS);

mod model_file;
use model_file::MODEL;

/// Where the report goes: semihosting on the target, stdout on the host.
trait Report {
    fn mismatch(&mut self, index: usize, case: &Case, word: usize, got: u32);
    fn decision_mismatch(&mut self, step: usize, word: usize, got: u32, expected: u32);
    fn summary(&mut self, passed: usize, failed: usize);
    fn model_refused(&mut self, error: firmware_core::model::ModelError);
}

/// Mismatches printed in full; the rest are only counted.
const MAX_PRINTED_MISMATCHES: usize = 20;

/// Runs every case; returns whether all passed.
fn run(report: &mut impl Report) -> bool {
    let (mut passed, mut failed) = (0, 0);
    for (index, case) in vectors::CASES.iter().enumerate() {
        let got = evaluate(case.kind, &case.input);
        match got
            .iter()
            .zip(case.expected.iter())
            .position(|(g, e)| g != e)
        {
            None => passed += 1,
            Some(word) => {
                if failed < MAX_PRINTED_MISMATCHES {
                    report.mismatch(index, case, word, got.get(word).copied().unwrap_or(0));
                }
                failed += 1;
            }
        }
    }
    // An image built with a model key loads only a model signed by it.
    if let Err(e) = model_file::check_signature() {
        report.model_refused(e);
        report.summary(passed, failed + vectors::TRACE_DECISIONS.len());
        return false;
    }
    let controller = trace::config().and_then(|config| {
        firmware_core::controller::Controller::new(MODEL, &config, trace::obstacles()).ok()
    });
    match controller {
        None => failed += vectors::TRACE_DECISIONS.len(),
        Some(mut controller) => {
            trace::replay(&mut controller, &vectors::TRACE_OBSERVATIONS, |i, got| {
                let expected = vectors::TRACE_DECISIONS.get(i).copied().unwrap_or_default();
                match got.iter().zip(expected.iter()).position(|(g, e)| g != e) {
                    None => passed += 1,
                    Some(word) => {
                        if failed < MAX_PRINTED_MISMATCHES {
                            report.decision_mismatch(i, word, got[word], expected[word]);
                        }
                        failed += 1;
                    }
                }
            })
        }
    }
    report.summary(passed, failed);
    failed == 0
}

fn kind_name(kind: Kind) -> &'static str {
    match kind {
        Kind::LineOfSight => "line-of-sight",
        Kind::FieldOfView => "field-of-view",
        Kind::Collision => "collision",
        Kind::Altitude => "altitude",
        Kind::SafetyFilter => "safety-filter",
    }
}

#[cfg(target_os = "none")]
mod target {
    use super::{kind_name, run, Case, Report};
    // Links cortex-m's single-core critical section, which semihosting output needs.
    use cortex_m as _;
    use cortex_m_rt::entry;
    use cortex_m_semihosting::{debug, hprintln};

    struct Semihosting;

    impl Report for Semihosting {
        fn mismatch(&mut self, index: usize, case: &Case, word: usize, got: u32) {
            hprintln!(
                "MISMATCH case {} ({}) word {}: target {:#010x}, host {:#010x}",
                index,
                kind_name(case.kind),
                word,
                got,
                case.expected.get(word).copied().unwrap_or(0)
            );
        }

        fn decision_mismatch(&mut self, step: usize, word: usize, got: u32, expected: u32) {
            hprintln!(
                "MISMATCH controller step {} word {}: target {:#010x}, host {:#010x}",
                step,
                word,
                got,
                expected
            );
        }

        fn summary(&mut self, passed: usize, failed: usize) {
            hprintln!("cortex-m4 parity: {} passed, {} failed", passed, failed);
        }

        fn model_refused(&mut self, error: firmware_core::model::ModelError) {
            hprintln!("model refused: {}", error);
        }
    }

    #[entry]
    fn main() -> ! {
        let ok = run(&mut Semihosting);
        debug::exit(if ok {
            debug::EXIT_SUCCESS
        } else {
            debug::EXIT_FAILURE
        });
        #[allow(clippy::empty_loop)]
        loop {}
    }

    #[panic_handler]
    fn panic(info: &core::panic::PanicInfo) -> ! {
        hprintln!("panic on target: {}", info);
        debug::exit(debug::EXIT_FAILURE);
        #[allow(clippy::empty_loop)]
        loop {}
    }
}

#[cfg(not(target_os = "none"))]
fn main() -> std::process::ExitCode {
    struct Stdout;

    impl Report for Stdout {
        fn mismatch(&mut self, index: usize, case: &Case, word: usize, got: u32) {
            println!(
                "MISMATCH case {index} ({}) word {word}: here {got:#010x}, build script {:#010x}",
                kind_name(case.kind),
                case.expected.get(word).copied().unwrap_or(0)
            );
        }

        fn decision_mismatch(&mut self, step: usize, word: usize, got: u32, expected: u32) {
            println!("MISMATCH controller step {step} word {word}: here {got:#010x}, build script {expected:#010x}");
        }

        fn summary(&mut self, passed: usize, failed: usize) {
            println!("host parity: {passed} passed, {failed} failed");
        }

        fn model_refused(&mut self, error: firmware_core::model::ModelError) {
            println!("model refused: {error}");
        }
    }

    if run(&mut Stdout) {
        std::process::ExitCode::SUCCESS
    } else {
        std::process::ExitCode::FAILURE
    }
}
