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
    /// Static RAM: data, bss, uninit.
    pub static_ram_bytes: u64,
    /// Peak stack of the decision loop, measured by painting.
    pub stack_peak_bytes: u64,
    /// Of which below the loop's own frame (the controller calls): what a
    /// firmware with the `Controller` in a static needs.
    pub stack_below_loop_bytes: u64,
    /// `size_of::<Controller>()` on the Cortex-M4.
    pub controller_struct_bytes: u64,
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
    /// Instructions per multiply-accumulate.
    pub instructions_per_mac: f64,
    /// Decisions measured.
    pub steps: u64,
    /// Host time per `Controller::step`, µs (criterion), when measured.
    pub host_step_us: Option<f64>,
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
    Ok(SizeReport {
        controller_code: controller,
        harness_code: harness,
        runtime_code: runtime,
        unattributed_code: text.saturating_sub(controller + harness + runtime),
        model_bytes,
        trace_bytes: trace,
        flash_bytes: get(".vector_table") + text + get(".rodata") + get(".data"),
        static_ram_bytes: get(".data") + get(".bss") + get(".uninit"),
        stack_peak_bytes: num("stack_peak_bytes")?,
        stack_below_loop_bytes: num("stack_below_loop_bytes")?,
        controller_struct_bytes: num("controller_bytes")?,
        sections,
    })
}

/// Instruction counts from the image's output.
pub fn latency_report(
    kv: &BTreeMap<String, String>,
    host_step_us: Option<f64>,
) -> Result<LatencyReport> {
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
    let macs = crate::qnet::macs_per_forward() as u64;
    Ok(LatencyReport {
        instructions_per_tick: per_tick,
        instructions_per_step: per_step,
        instructions_per_forward: per_forward,
        macs_per_forward: macs,
        instructions_per_mac: per_forward / macs as f64,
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

/// Mean host time of a `Controller::step`, µs, from criterion's estimates
/// (`cargo bench -p firmware-core --bench controller_step`), if present.
pub fn host_step_us(root: &Path) -> Option<f64> {
    let path = root.join("target/criterion/controller_step/new/estimates.json");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    v["mean"]["point_estimate"].as_f64().map(|ns| ns / 1000.0)
}

/// The two reports as markdown.
pub fn markdown(size: &SizeReport, latency: &LatencyReport) -> (String, String) {
    let kib = |b: u64| b as f64 / 1024.0;
    let static_controller =
        size.static_ram_bytes + size.controller_struct_bytes + size.stack_below_loop_bytes;
    let mut s = String::from(
        "# Cortex-M4 image: flash and RAM\n\n\
         The decision-loop image (`firmware-core/cortex-m4`, bin `decision-loop`): \
         firmware-core's controller, the shipped model and the recorded trace, \
         linked with cortex-m-rt and rust-lld for an STM32F405 (QEMU `netduinoplus2`), \
         release, LTO. Regenerate: `cargo run --release -p sim-host -- device-report`.\n\n\
         | section | bytes |\n|---|---|\n",
    );
    for (k, v) in &size.sections {
        s += &format!("| `{k}` | {v} |\n");
    }
    s += &format!(
        "\n| part | bytes | KiB |\n|---|---|---|\n\
         | controller code (firmware-core: observation, int8 network, safety filter, geometry) | {} | {:.1} |\n\
         | model weights and tables (the `.tfdq` file) | {} | {:.1} |\n\
         | runtime and startup (cortex-m-rt, semihosting, formatting, panics, builtins) | {} | {:.1} |\n\
         | measuring harness code (SysTick, stack paint) | {} | {:.1} |\n\
         | recorded trace (harness data) | {} | {:.1} |\n\
         | code not covered by a sized symbol | {} | {:.1} |\n\
         | **flash in all** | {} | {:.1} |\n\
         | static RAM (`.data` + `.bss` + `.uninit`) | {} | {:.1} |\n\
         | peak stack of the decision loop (painted) | {} | {:.1} |\n\
         | **RAM in all** (static + peak stack) | {} | {:.1} |\n\
         | `size_of::<Controller>()` on the M4 (inside the stack figure) | {} | {:.1} |\n\
         | stack below the loop's frame (the controller's calls) | {} | {:.1} |\n\
         | RAM with the `Controller` in a static (computed from the rows above: static + `Controller` + calls) | {} | {:.1} |\n",
        size.controller_code, kib(size.controller_code),
        size.model_bytes, kib(size.model_bytes),
        size.runtime_code, kib(size.runtime_code),
        size.harness_code, kib(size.harness_code),
        size.trace_bytes, kib(size.trace_bytes),
        size.unattributed_code, kib(size.unattributed_code),
        size.flash_bytes, kib(size.flash_bytes),
        size.static_ram_bytes, kib(size.static_ram_bytes),
        size.stack_peak_bytes, kib(size.stack_peak_bytes),
        size.static_ram_bytes + size.stack_peak_bytes, kib(size.static_ram_bytes + size.stack_peak_bytes),
        size.controller_struct_bytes, kib(size.controller_struct_bytes),
        size.stack_below_loop_bytes, kib(size.stack_below_loop_bytes),
        static_controller, kib(static_controller),
    );
    s += "\nCode is attributed by symbol after LTO: firmware-core functions inlined into the \
          loop count as controller code. The peak stack includes the harness's `main` frame, \
          which holds the `Controller` and the `Result` it is returned in; a firmware that keeps \
          the `Controller` in a static needs the last row.\n";
    let l = latency;
    let host = l.host_step_us.map_or(
        "not measured (run `cargo bench -p firmware-core --bench controller_step` first)".into(),
        |us| format!("{us:.1} µs"),
    );
    let t = format!(
        "# Cortex-M4 latency (instructions under QEMU)\n\n\
         QEMU `netduinoplus2`, `-icount shift=0`: one instruction per virtual nanosecond, \
         counted with SysTick ({:.3} instructions per tick, calibrated on a loop of known length). \
         **These are instructions, not cycles**: QEMU models no pipeline and no flash wait states. \
         Regenerate: `cargo run --release -p sim-host -- device-report`.\n\n\
         | what | value |\n|---|---|\n\
         | instructions per `Controller::step` (mean of {} decisions of the trace) | {:.0} |\n\
         | instructions per Q-network forward | {:.0} |\n\
         | multiply-accumulates per forward | {} |\n\
         | instructions per multiply-accumulate | {:.2} |\n\
         | host time per `Controller::step` (criterion, x86_64) | {} |\n",
        l.instructions_per_tick,
        l.steps,
        l.instructions_per_step,
        l.instructions_per_forward,
        l.macs_per_forward,
        l.instructions_per_mac,
        host
    );
    (s, t)
}
