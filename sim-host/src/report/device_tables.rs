//! The device report as markdown: `reports/size.md`, `reports/latency.md`
//! and the README summary `reports/device.md`, beside CMSIS-NN on the same
//! layer shapes.

use crate::report::device_report::{
    LatencyReport, SignatureReport, SizeReport, HOST_RUNS, HOST_STEPS,
};

/// CMSIS-NN's instructions per MAC on this network's layer shapes, as
/// measured once (`arm_convolve_s8`, `arm_fully_connected_per_channel_s8`,
/// GCC 12 -O3 with DSP, the same QEMU counting): a reference, not re-measured here.
const CMSIS_NN: [(&str, f64); 5] = [
    ("conv0", 4.94),
    ("conv1", 2.88),
    ("conv2", 2.48),
    ("fc1", 2.28),
    ("fc2", 3.23),
];

/// CMSIS-NN's whole forward (with input quantization), same source.
const CMSIS_NN_FORWARD: f64 = 3.51;

/// The two reports as markdown.
pub fn markdown(
    size: &SizeReport,
    latency: &LatencyReport,
    signature: &SignatureReport,
) -> (String, String) {
    let kib = |b: u64| b as f64 / 1024.0;
    let mut s = String::from(
        "# Cortex-M4 image: flash and RAM\n\n\
         The decision-loop image (`firmware-m4`, bin `decision-loop`): \
         firmware-core's controller and its workspace in statics, the shipped model and the recorded trace, \
         linked with cortex-m-rt and rust-lld for an STM32F405 (QEMU `netduinoplus2`), \
         profile `firmware` (release, LTO, `-Os`). Regenerate: `cargo run --release -p sim-host -- device-report`.\n\n\
         | section | bytes |\n|---|---|\n",
    );
    for (k, v) in &size.sections {
        s += &format!("| `{k}` | {v} |\n");
    }
    s += &format!(
        "\n| part | bytes | KiB |\n|---|---|---|\n\
         | **controller code** (firmware-core: observation, integer network, safety filter, geometry) | {} | {:.1} |\n",
        size.controller_code,
        kib(size.controller_code)
    );
    for (group, bytes) in &size.controller_code_by_group {
        s += &format!(
            "| &nbsp;&nbsp;of which {group} | {bytes} | {:.1} |\n",
            kib(*bytes)
        );
    }
    s += &format!(
        "| model weights and tables (the `.tfdq` file) | {} | {:.1} |\n\
         | runtime and startup (cortex-m-rt, semihosting, formatting, panics, builtins) | {} | {:.1} |\n\
         | measuring harness code (SysTick, stack paint) | {} | {:.1} |\n\
         | recorded trace (harness data) | {} | {:.1} |\n\
         | code not covered by a sized symbol | {} | {:.1} |\n\
         | **flash in all** | {} | {:.1} |\n\
         | static RAM (`.data` + `.bss` + `.uninit`) | {} | {:.1} |\n\
         | &nbsp;&nbsp;of which the workspace: the network's arena or the plan's scratch (`size_of::<Workspace>()`) | {} | {:.1} |\n\
         | &nbsp;&nbsp;of which the `Controller` (`size_of`, workspace borrowed) | {} | {:.1} |\n\
         | peak stack of the whole run (painted: load and self-tests, decisions, timing) | {} | {:.1} |\n\
         | **RAM in all** (static + peak stack) | {} | {:.1} |\n",
        size.model_bytes, kib(size.model_bytes),
        size.runtime_code, kib(size.runtime_code),
        size.harness_code, kib(size.harness_code),
        size.trace_bytes, kib(size.trace_bytes),
        size.unattributed_code, kib(size.unattributed_code),
        size.flash_bytes, kib(size.flash_bytes),
        size.static_ram_bytes, kib(size.static_ram_bytes),
        size.workspace_bytes, kib(size.workspace_bytes),
        size.controller_struct_bytes, kib(size.controller_struct_bytes),
        size.stack_peak_bytes, kib(size.stack_peak_bytes),
        size.ram_bytes, kib(size.ram_bytes),
    );
    s += "\n| phase (painted afresh, measured from the top of RAM) | peak stack, bytes |\n|---|---|\n";
    for (phase, bytes) in &size.stack_peak_by_phase {
        s += &format!("| {phase} | {bytes} |\n");
    }
    s += &format!(
        "\nAn image built with a model public key (`TFDQ_MODEL_KEY`) adds the Ed25519 verifier \
         and the texts of a refused model's report (an image without a key refuses nothing): \
         {} bytes of flash beyond this image (less the signature trailer), and a peak stack of {} B \
         while it verifies.\n",
        signature.verify_flash_bytes, signature.verify_stack_peak_bytes
    );
    s += "\nCode is attributed by symbol after LTO: a function inlined into another counts in \
          the group of the one it landed in. The static RAM includes the harness's few statics.\n";
    let l = latency;
    let mut t = format!(
        "# Cortex-M4 latency (instructions under QEMU)\n\n\
         QEMU `netduinoplus2`, `-icount shift=0`: one instruction per virtual nanosecond, \
         counted with SysTick ({:.3} instructions per tick, calibrated on a loop of known length). \
         **These are instructions, not cycles**: QEMU models no pipeline and no flash wait states. \
         Regenerate: `cargo run --release -p sim-host -- device-report`.\n\n\
         | what | value |\n|---|---|\n\
         | instructions per `Controller::step` (mean of {} decisions of the trace) | {:.0} |\n\
         | of which the network's steps / the recovery plan's ({} steps, roads known from the trace's middle) / the largest | {:.0} / {} / {:.0} |\n\
         | the costliest recovery plan measured (belief of {} states; of the trace's plans and, from every level, the fullest belief and one gathered under the UAV) | {:.0} |\n\
         | instructions per Q-network forward | {:.0} |\n\
         | multiply-accumulates per forward | {} |\n\
         | **instructions per multiply-accumulate, whole forward** | **{:.2}** (CMSIS-NN: {CMSIS_NN_FORWARD}) |\n\
         | instructions to load the model (parse, header and 6 layer digests, {} self-test vectors) | {:.0} |\n\
         | instructions to verify the model's Ed25519 signature (an image built with `TFDQ_MODEL_KEY`) | {:.0} |\n\
         | host time per `Controller::step` (x86_64, this run: the fastest of {HOST_RUNS} runs of {HOST_STEPS} decisions) | {:.1} µs |\n\n\
         | stage | instructions | MACs | instructions per MAC | CMSIS-NN |\n|---|---|---|---|---|\n",
        l.instructions_per_tick,
        l.steps,
        l.instructions_per_step,
        l.recovery_steps,
        l.instructions_per_network_step,
        l.instructions_per_recovery_step
            .map_or("–".to_string(), |v| format!("{v:.0}")),
        l.instructions_max_step,
        l.full_plan_states,
        l.instructions_full_plan,
        l.instructions_per_forward,
        l.macs_per_forward,
        l.instructions_per_mac,
        firmware_core::model::MIN_SELF_TESTS,
        l.instructions_per_load,
        signature.verify_instructions,
        l.host_step_us,
    );
    for stage in &l.stages {
        let cmsis = CMSIS_NN
            .iter()
            .find(|(n, _)| *n == stage.stage)
            .map_or("–".to_string(), |(_, v)| format!("{v:.2}"));
        t += &format!(
            "| {} | {:.0} | {} | {} | {cmsis} |\n",
            stage.stage,
            stage.instructions,
            stage.macs,
            stage
                .instructions_per_mac
                .map_or("–".to_string(), |v| format!("{v:.2}")),
        );
    }
    t += "\nStages are timed with a probe between them (a SysTick read each, inside the figures). \
          CMSIS-NN's figures were measured once on the same shapes and counting (GCC 12 -O3 \
          with DSP), quoted, not re-measured here.\n";
    (s, t)
}

/// The device goals, each with its measured figure: the README's
/// Cortex-M4 section (pasted by `sim-host readme`).
pub fn summary(size: &SizeReport, latency: &LatencyReport, signature: &SignatureReport) -> String {
    let met = |ok: bool| if ok { "met" } else { "not met" };
    let worst = latency
        .stages
        .iter()
        .filter_map(|s| s.instructions_per_mac.map(|v| (s.stage.as_str(), v)))
        .fold(("–", 0.0f64), |w, s| if s.1 > w.1 { s } else { w });
    let mut t = format!(
        "QEMU `netduinoplus2`, `-icount shift=0`, SysTick calibrated on a loop of known length: \
         instructions, not cycles. Full tables: [reports/size.md](reports/size.md), \
         [reports/latency.md](reports/latency.md).\n\n\
         | what | value | goal |\n|---|---|---|\n\
         | instructions per `Controller::step`: network / recovery plan (mean) / largest | {:.0} / {} / {:.0} | |\n\
         | instructions of the costliest recovery plan measured (belief of {} states) | {:.0} | ≤ 1 M: {} |\n\
         | instructions per Q-network forward / per MAC | {:.0} / {:.2} | ≤ 1.5 per MAC: {} (CMSIS-NN on these shapes: {CMSIS_NN_FORWARD}) |\n\
         | most instructions per MAC in one layer | {} {:.2} | ≤ 2.0: {} |\n\
         | instructions to load the model and run its self-tests | {:.0} | |\n\
         | a signed model (image built with `TFDQ_MODEL_KEY`): instructions to verify / flash the key adds (the verifier, the refusal's texts) / the unsigned model | {:.0} / {} B / \"{}\" | |\n\
         | host time per `Controller::step` (x86_64, same run, fastest of {HOST_RUNS}) | {:.1} µs | |\n\
         | controller code (flash) | {} B | ≤ 16 KiB: {} |\n\
         | model in flash / whole image | {} B / {} B | |\n\
         | RAM: static (workspace {} B, `Controller` {} B) + peak stack | {} B + {} B = {} B | ≤ 16 KiB: {} |\n\n\
         | layer | instructions per MAC | CMSIS-NN |\n|---|---|---|\n",
        latency.instructions_per_network_step,
        latency
            .instructions_per_recovery_step
            .map_or("–".to_string(), |v| format!("{v:.0}")),
        latency.instructions_max_step,
        latency.full_plan_states,
        latency.instructions_full_plan,
        met(latency.instructions_full_plan <= 1e6),
        latency.instructions_per_forward,
        latency.instructions_per_mac,
        met(latency.instructions_per_mac <= 1.5),
        worst.0,
        worst.1,
        met(worst.1 <= 2.0),
        latency.instructions_per_load,
        signature.verify_instructions,
        signature.verify_flash_bytes,
        // Its first clause: the whole line is in signature.json.
        signature
            .unsigned_refusal
            .split(',')
            .next()
            .unwrap_or_default(),
        latency.host_step_us,
        size.controller_code,
        met(size.controller_code <= 16 * 1024),
        size.model_bytes,
        size.flash_bytes,
        size.workspace_bytes,
        size.controller_struct_bytes,
        size.static_ram_bytes,
        size.stack_peak_bytes,
        size.ram_bytes,
        met(size.ram_bytes <= 16 * 1024),
    );
    for stage in &latency.stages {
        if let Some(v) = stage.instructions_per_mac {
            let cmsis = CMSIS_NN
                .iter()
                .find(|(n, _)| *n == stage.stage)
                .map_or("–".to_string(), |(_, c)| format!("{c:.2}"));
            t += &format!("| {} | {v:.2} | {cmsis} |\n", stage.stage);
        }
    }
    t
}
