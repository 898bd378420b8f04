//! The Cortex-M4 reports: flash and RAM of the decision-loop image (ELF
//! sections read with `object`, code split by symbol into controller,
//! harness and runtime), and instructions per `Controller::step` and per
//! Q-network forward under QEMU with `-icount shift=0`.

use anyhow::{anyhow, bail, Context, Result};
use object::{Object, ObjectSection, ObjectSymbol, SymbolKind};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

/// The image, as cargo builds it.
pub const ELF: &str = "target/thumbv7em-none-eabihf/release/decision-loop";

/// Flash and RAM of the image.
#[derive(Clone, Debug, Serialize)]
pub struct SizeReport {
    /// Bytes per section (`.vector_table`, `.text`, `.rodata`, `.data`, `.bss`, `.uninit`).
    pub sections: BTreeMap<String, u64>,
    /// `.text` of firmware-core's controller (everything not harness or runtime).
    pub controller_code: u64,
    /// The controller code by group of functions (after LTO: what was
    /// inlined counts where it landed).
    pub controller_code_by_group: BTreeMap<String, u64>,
    /// `.text` of the measuring harness (SysTick, stack paint, printing).
    pub harness_code: u64,
    /// `.text` of startup, semihosting, formatting, panics, compiler builtins.
    pub runtime_code: u64,
    /// `.text` not covered by a sized symbol (alignment).
    pub unattributed_code: u64,
    /// The model file linked into `.rodata`.
    pub model_bytes: u64,
    /// The recorded trace in `.rodata` (harness data).
    pub trace_bytes: u64,
    /// Flash: vector table, text, rodata, data.
    pub flash_bytes: u64,
    /// Static RAM: data, bss, uninit (the `Controller` and its arena are statics).
    pub static_ram_bytes: u64,
    /// `size_of::<Controller>()` on the M4, arena borrowed.
    pub controller_struct_bytes: u64,
    /// `size_of::<Arena>()`.
    pub arena_bytes: u64,
    /// Peak stack of the whole run (model load with its self-tests, the
    /// decision loop, the timing), measured by painting.
    pub stack_peak_bytes: u64,
    /// Static RAM + peak stack.
    pub ram_bytes: u64,
}

/// One stage of the forward pass on the Cortex-M4.
#[derive(Clone, Debug, Serialize)]
pub struct StageLatency {
    /// Stage name.
    pub stage: String,
    /// Instructions per forward.
    pub instructions: f64,
    /// Multiply-accumulates per forward (0 for quantization stages).
    pub macs: u64,
    /// Instructions per multiply-accumulate (`None` without MACs).
    pub instructions_per_mac: Option<f64>,
}

/// Instructions on the Cortex-M4 under QEMU.
#[derive(Clone, Debug, Serialize)]
pub struct LatencyReport {
    /// Instructions per SysTick tick, from a loop of known length.
    pub instructions_per_tick: f64,
    /// Instructions per `Controller::step` (mean over the trace).
    pub instructions_per_step: f64,
    /// Instructions per Q-network forward.
    pub instructions_per_forward: f64,
    /// Multiply-accumulates per forward.
    pub macs_per_forward: u64,
    /// Instructions per multiply-accumulate, whole forward.
    pub instructions_per_mac: f64,
    /// The forward stage by stage (timed with a probe between stages).
    pub stages: Vec<StageLatency>,
    /// Instructions to parse the model and run its self-tests.
    pub instructions_per_load: f64,
    /// Decisions measured.
    pub steps: u64,
    /// Host time per `Controller::step`, µs, measured in the same run.
    pub host_step_us: f64,
}

/// Multiply-accumulates of each stage of the shipped network: input grid,
/// conv 0–2, scalars, fc1, fc2.
fn stage_macs() -> [(&'static str, u64); 7] {
    use crate::policy::qnet::{CONV_CHANNELS, CONV_STRIDES, HIDDEN, OUTPUTS};
    use firmware_core::observe::{GRID_CHANNELS, GRID_SIZE, SCALARS};
    let mut conv = [0u64; 3];
    let (mut inputs, mut side) = (GRID_CHANNELS, GRID_SIZE);
    for ((macs, &out), &stride) in conv.iter_mut().zip(&CONV_CHANNELS).zip(&CONV_STRIDES) {
        side = (side - 1) / stride + 1;
        *macs = (side * side * out * inputs * 9) as u64;
        inputs = out;
    }
    let flat = side * side * inputs;
    [
        ("input_grid", 0),
        ("conv0", conv[0]),
        ("conv1", conv[1]),
        ("conv2", conv[2]),
        ("scalars", 0),
        ("fc1", ((flat + SCALARS) * HIDDEN) as u64),
        ("fc2", (HIDDEN * OUTPUTS) as u64),
    ]
}

/// The function group a controller symbol belongs to.
fn group(name: &str) -> &'static str {
    [
        ("firmware_core::qnet::kernels", "int8 kernels"),
        ("firmware_core::qnet", "Q-network: forward, self-tests"),
        ("firmware_core::model", "model parser"),
        ("firmware_core::geometry", "geometry"),
        ("firmware_core::observe", "observation encoder"),
        ("firmware_core::safety", "safety filter"),
        ("firmware_core::controller", "controller step"),
        ("firmware_core::", "actions, track, configuration"),
        ("libm", "libm"),
        ("rand_chacha", "ChaCha8"),
        ("rand_core", "ChaCha8"),
    ]
    .iter()
    .find(|(prefix, _)| name.contains(prefix))
    .map_or("other", |(_, g)| g)
}

fn is_runtime(name: &str) -> bool {
    [
        "cortex_m_rt",
        "cortex_m_semihosting",
        "cortex_m::",
        "core::fmt",
        "core::num::flt2dec",
        "core::num::bignum",
        "core::panicking",
        "core::result::unwrap_failed",
        "core::str::",
        "core::slice::index",
        "core::option::",
        "compiler_builtins",
        "__aeabi",
        "Reset",
        "DefaultHandler",
        "HardFault",
        "DefaultPreInit",
        "_critical_section",
        "rust_begin_unwind",
        "<&T as core::fmt",
        "memcpy",
        "memset",
        "memmove",
        "memcmp",
    ]
    .iter()
    .any(|k| name.contains(k))
}

fn is_harness(name: &str) -> bool {
    name.contains("decision_loop::target") || name.contains("decision_loop::main")
}

/// Reads the image's sections and symbols.
pub fn size_report(
    elf: &[u8],
    kv: &BTreeMap<String, String>,
    model_bytes: u64,
) -> Result<SizeReport> {
    let file = object::File::parse(elf).context("not an ELF file")?;
    let mut sections = BTreeMap::new();
    for s in file.sections() {
        let name = s.name().unwrap_or("").to_string();
        if [
            ".vector_table",
            ".text",
            ".rodata",
            ".data",
            ".bss",
            ".uninit",
        ]
        .contains(&name.as_str())
        {
            sections.insert(name, s.size());
        }
    }
    let text_index = file.section_by_name(".text").map(|s| s.index());
    let (mut controller, mut harness, mut runtime, mut trace) = (0, 0, 0, 0);
    let mut groups = BTreeMap::new();
    for sym in file.symbols() {
        let name = format!("{:#}", rustc_demangle::demangle(sym.name().unwrap_or("")));
        if sym.kind() == SymbolKind::Data && name.contains("TRACE_OBSERVATIONS") {
            trace += sym.size();
        }
        if sym.kind() != SymbolKind::Text || sym.section_index() != text_index {
            continue;
        }
        if is_harness(&name) {
            harness += sym.size();
        } else if is_runtime(&name) {
            runtime += sym.size();
        } else {
            controller += sym.size();
            *groups.entry(group(&name).to_string()).or_insert(0) += sym.size();
        }
    }
    let get = |k: &str| sections.get(k).copied().unwrap_or(0);
    let text = get(".text");
    let num = |k: &str| -> Result<u64> {
        kv.get(k)
            .ok_or_else(|| anyhow!("the image did not print {k}"))?
            .parse()
            .with_context(|| format!("{k} is not a number"))
    };
    let static_ram = get(".data") + get(".bss") + get(".uninit");
    let stack = num("stack_peak_bytes")?;
    Ok(SizeReport {
        controller_code: controller,
        controller_code_by_group: groups,
        harness_code: harness,
        runtime_code: runtime,
        unattributed_code: text.saturating_sub(controller + harness + runtime),
        model_bytes,
        trace_bytes: trace,
        flash_bytes: get(".vector_table") + text + get(".rodata") + get(".data"),
        static_ram_bytes: static_ram,
        controller_struct_bytes: num("controller_bytes")?,
        arena_bytes: num("arena_bytes")?,
        stack_peak_bytes: stack,
        ram_bytes: static_ram + stack,
        sections,
    })
}

/// Instruction counts from the image's output.
pub fn latency_report(kv: &BTreeMap<String, String>, host_step_us: f64) -> Result<LatencyReport> {
    let num = |k: &str| -> Result<f64> {
        kv.get(k)
            .ok_or_else(|| anyhow!("the image did not print {k}"))?
            .parse()
            .with_context(|| format!("{k} is not a number"))
    };
    let per_tick = num("calibration_instructions")? / num("calibration_ticks")?;
    let empty = num("empty_ticks")?;
    let steps = num("steps")?;
    let forwards = num("forwards")?;
    let per_step = (num("step_ticks")? / steps - empty) * per_tick;
    let per_forward = (num("forward_ticks")? / forwards - empty) * per_tick;
    let macs = crate::policy::qnet::macs_per_forward() as u64;
    let mut stages = Vec::new();
    for (stage, stage_macs) in stage_macs() {
        let instructions = num(&format!("stage_ticks_{stage}"))? / forwards * per_tick;
        stages.push(StageLatency {
            stage: stage.to_string(),
            instructions,
            macs: stage_macs,
            instructions_per_mac: (stage_macs > 0).then(|| instructions / stage_macs as f64),
        });
    }
    Ok(LatencyReport {
        instructions_per_tick: per_tick,
        instructions_per_step: per_step,
        instructions_per_forward: per_forward,
        macs_per_forward: macs,
        instructions_per_mac: per_forward / macs as f64,
        stages,
        instructions_per_load: (num("load_ticks")? - empty) * per_tick,
        steps: steps as u64,
        host_step_us,
    })
}

/// `key: value` lines of the image's output.
pub fn parse_output(text: &str) -> BTreeMap<String, String> {
    text.lines()
        .filter_map(|l| l.split_once(": "))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect()
}

/// Builds the image, runs it under QEMU with `-icount shift=0`, and returns
/// the ELF bytes and the image's output.
pub fn build_and_run(root: &Path) -> Result<(Vec<u8>, String)> {
    let status = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .current_dir(root)
        .args([
            "build",
            "-p",
            "firmware-m4",
            "--release",
            "--target",
            "thumbv7em-none-eabihf",
            "--bin",
            "decision-loop",
        ])
        .status()
        .context("cannot run cargo")?;
    if !status.success() {
        bail!("building the Cortex-M4 image failed");
    }
    let elf_path = root.join(ELF);
    let elf =
        std::fs::read(&elf_path).with_context(|| format!("cannot read {}", elf_path.display()))?;
    let out = Command::new("qemu-system-arm")
        .args([
            "-cpu",
            "cortex-m4",
            "-machine",
            "netduinoplus2",
            "-nographic",
            "-semihosting-config",
            "enable=on,target=native",
            "-icount",
            "shift=0",
            "-kernel",
        ])
        .arg(&elf_path)
        .output()
        .context("cannot run qemu-system-arm (bash .ci/setup installs it)")?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    if !out.status.success() {
        bail!(
            "the image failed under QEMU:\n{text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok((elf, text))
}

/// Decisions timed on the host.
const HOST_STEPS: u32 = 5000;

/// Mean host time of a `Controller::step`, µs: the shipped model, the
/// default configuration, three buildings, a target driving along a road,
/// [`HOST_STEPS`] decisions with the UAV flying each setpoint.
pub fn host_step_us(model: &[u8]) -> Result<f64> {
    use firmware_core::controller::{Controller, Observation};
    use firmware_core::geometry::{Obstacle, ObstacleMap};
    let config = firmware_core::config::Config::default()
        .validate()
        .map_err(|e| anyhow!("default configuration: {e:?}"))?;
    let mut map = ObstacleMap::new();
    for (x, y, r, h) in [
        (37.5, 62.5, 6.0, 40.0),
        (62.5, 37.5, 8.0, 12.0),
        (87.5, 62.5, 4.0, 25.0),
    ] {
        let o = Obstacle::new(x, y, r, h).map_err(|e| anyhow!("obstacle: {e:?}"))?;
        map.push(o).map_err(|e| anyhow!("obstacle map: {e:?}"))?;
    }
    let model = crate::policy::model_bytes::ModelBytes::new(model);
    let mut controller = Controller::new(model.as_bytes(), &config, map)
        .map_err(|e| anyhow!("the shipped model: {e}"))?;
    let mut uav = [0.0f32, 50.0, 10.0];
    let start = std::time::Instant::now();
    for i in 0..HOST_STEPS {
        let target = Some([(4.0 * i as f32) % 100.0, 50.0]);
        let d = controller.step(u64::from(i) * 1000, &Observation { uav, target });
        if let Some(p) = d.setpoint {
            uav = [p.horizontal().x, p.horizontal().y, p.z()];
        }
    }
    Ok(start.elapsed().as_secs_f64() * 1e6 / f64::from(HOST_STEPS))
}

/// CMSIS-NN's instructions per MAC on this network's layer shapes, as
/// measured in issue 12 (`arm_convolve_s8`, `arm_fully_connected_per_channel_s8`,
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
pub fn markdown(size: &SizeReport, latency: &LatencyReport) -> (String, String) {
    let kib = |b: u64| b as f64 / 1024.0;
    let mut s = String::from(
        "# Cortex-M4 image: flash and RAM\n\n\
         The decision-loop image (`firmware-core/cortex-m4`, bin `decision-loop`): \
         firmware-core's controller and its arena in statics, the shipped model and the recorded trace, \
         linked with cortex-m-rt and rust-lld for an STM32F405 (QEMU `netduinoplus2`), \
         release, LTO. Regenerate: `cargo run --release -p sim-host -- device-report`.\n\n\
         | section | bytes |\n|---|---|\n",
    );
    for (k, v) in &size.sections {
        s += &format!("| `{k}` | {v} |\n");
    }
    s += &format!(
        "\n| part | bytes | KiB |\n|---|---|---|\n\
         | **controller code** (firmware-core: observation, int8 network, safety filter, geometry) | {} | {:.1} |\n",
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
         | &nbsp;&nbsp;of which the arena (`size_of::<Arena>()`) | {} | {:.1} |\n\
         | &nbsp;&nbsp;of which the `Controller` (`size_of`, arena borrowed) | {} | {:.1} |\n\
         | peak stack of the whole run (painted: load and self-tests, decisions, timing) | {} | {:.1} |\n\
         | **RAM in all** (static + peak stack) | {} | {:.1} |\n",
        size.model_bytes, kib(size.model_bytes),
        size.runtime_code, kib(size.runtime_code),
        size.harness_code, kib(size.harness_code),
        size.trace_bytes, kib(size.trace_bytes),
        size.unattributed_code, kib(size.unattributed_code),
        size.flash_bytes, kib(size.flash_bytes),
        size.static_ram_bytes, kib(size.static_ram_bytes),
        size.arena_bytes, kib(size.arena_bytes),
        size.controller_struct_bytes, kib(size.controller_struct_bytes),
        size.stack_peak_bytes, kib(size.stack_peak_bytes),
        size.ram_bytes, kib(size.ram_bytes),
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
         | instructions per Q-network forward | {:.0} |\n\
         | multiply-accumulates per forward | {} |\n\
         | **instructions per multiply-accumulate, whole forward** | **{:.2}** (CMSIS-NN: {CMSIS_NN_FORWARD}) |\n\
         | instructions to load the model (parse, 6 layer tests, {} self-test vectors) | {:.0} |\n\
         | host time per `Controller::step` (x86_64, this run, {HOST_STEPS} decisions) | {:.1} µs |\n\n\
         | stage | instructions | MACs | instructions per MAC | CMSIS-NN |\n|---|---|---|---|---|\n",
        l.instructions_per_tick,
        l.steps,
        l.instructions_per_step,
        l.instructions_per_forward,
        l.macs_per_forward,
        l.instructions_per_mac,
        firmware_core::model::MIN_SELF_TESTS,
        l.instructions_per_load,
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
          CMSIS-NN's figures are issue 12's measurement on the same shapes and counting, quoted, \
          not re-measured here.\n";
    (s, t)
}

/// The goals of issue 12, each with its measured figure: the README's
/// Cortex-M4 section (pasted by `sim-host readme`).
pub fn summary(size: &SizeReport, latency: &LatencyReport) -> String {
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
         | instructions per `Controller::step` | {:.0} | |\n\
         | instructions per Q-network forward / per MAC | {:.0} / {:.2} | ≤ 1.5 per MAC: {} (CMSIS-NN on these shapes: {CMSIS_NN_FORWARD}) |\n\
         | most instructions per MAC in one layer | {} {:.2} | ≤ 2.0: {} |\n\
         | instructions to load the model and run its self-tests | {:.0} | |\n\
         | host time per `Controller::step` (x86_64, same run) | {:.1} µs | |\n\
         | controller code (flash) | {} B | ≤ 16 KiB: {} |\n\
         | model in flash / whole image | {} B / {} B | |\n\
         | RAM: static (arena {} B, `Controller` {} B) + peak stack | {} B + {} B = {} B | ≤ 16 KiB: {} |\n\n\
         | layer | instructions per MAC | CMSIS-NN |\n|---|---|---|\n",
        latency.instructions_per_step,
        latency.instructions_per_forward,
        latency.instructions_per_mac,
        met(latency.instructions_per_mac <= 1.5),
        worst.0,
        worst.1,
        met(worst.1 <= 2.0),
        latency.instructions_per_load,
        latency.host_step_us,
        size.controller_code,
        met(size.controller_code <= 16 * 1024),
        size.model_bytes,
        size.flash_bytes,
        size.arena_bytes,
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
