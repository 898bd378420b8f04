//! The Cortex-M4 reports: flash and RAM of the decision-loop image (ELF
//! sections read with `object`, code split by symbol into controller,
//! harness and runtime), and instructions per `Controller::step` and per
//! Q-network forward under QEMU with `-icount shift=0`.

pub use crate::report::device_tables::{markdown, summary};
use anyhow::{anyhow, bail, Context, Result};
use object::{Object, ObjectSection, ObjectSymbol, SymbolKind};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

/// The image, as cargo builds it.
pub const ELF: &str = "target/thumbv7em-none-eabihf/firmware/decision-loop";

/// Flash and RAM of the image.
#[derive(Clone, Debug, Serialize)]
pub struct SizeReport {
    /// Bytes per section (`.vector_table`, `.text`, `.rodata`, `.data`, `.bss`, `.uninit`).
    pub sections: BTreeMap<String, u64>,
    /// `.text` of firmware-core's controller (everything not harness or
    /// runtime), and the runtime routines its functions call and nothing
    /// else does (followed through direct calls).
    pub controller_code: u64,
    /// The controller code by group of functions (after LTO: what was
    /// inlined counts where it landed).
    pub controller_code_by_group: BTreeMap<String, u64>,
    /// `.text` of the measuring harness (SysTick, stack paint, printing).
    pub harness_code: u64,
    /// `.text` of startup, semihosting, formatting, panics, compiler
    /// builtins (those the controller alone calls are its code).
    pub runtime_code: u64,
    /// `.text` not covered by a sized symbol (alignment).
    pub unattributed_code: u64,
    /// The model file linked into `.rodata`.
    pub model_bytes: u64,
    /// The recorded trace in `.rodata` (harness data).
    pub trace_bytes: u64,
    /// Flash: vector table, text, rodata, data.
    pub flash_bytes: u64,
    /// Static RAM: data, bss, uninit (the `Controller` and its workspace are statics).
    pub static_ram_bytes: u64,
    /// `size_of::<Controller>()` on the M4, workspace borrowed.
    pub controller_struct_bytes: u64,
    /// `size_of::<Workspace>()`.
    pub workspace_bytes: u64,
    /// Peak stack of the whole run (model load with its self-tests, the
    /// decision loop, the timing), measured by painting.
    pub stack_peak_bytes: u64,
    /// The peak of each phase, each painted afresh (`verify`: the model's
    /// signature, if the image has a key; `load`: parse and self-tests;
    /// `decide`: the trace's decisions, recovery among them; `forward`:
    /// the timed forwards; `plan`: the costliest plans timed alone).
    pub stack_peak_by_phase: BTreeMap<String, u64>,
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
    /// Of those, the mean of the steps the network decided.
    pub instructions_per_network_step: f64,
    /// The mean of the steps the recovery plan decided (the trace's second
    /// half knows the roads); `None` when none did.
    pub instructions_per_recovery_step: Option<f64>,
    /// Steps the recovery plan decided.
    pub recovery_steps: u64,
    /// The largest single step.
    pub instructions_max_step: f64,
    /// The costliest recovery plan measured: of every plan of the trace
    /// (timed again alone), and of the fullest belief (every junction's
    /// every way out) and one gathered under the UAV, from every level.
    pub instructions_full_plan: f64,
    /// The states of its belief (before the look-ahead's merge and cut).
    pub full_plan_states: u64,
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
        ("firmware_core::qnet::kernels", "integer kernels"),
        ("firmware_core::qnet", "Q-network: forward, self-tests"),
        ("firmware_core::model", "model parser"),
        ("firmware_core::geometry", "geometry"),
        ("firmware_core::observe", "observation encoder"),
        ("firmware_core::safety", "safety filter"),
        ("firmware_core::controller", "controller step"),
        ("firmware_core::rng", "ChaCha8"),
        ("firmware_core::roads", "road belief and recovery plan"),
        ("firmware_core::belief", "road belief and recovery plan"),
        ("firmware_core::recovery", "road belief and recovery plan"),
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

/// The image's own code: its `main` (and cortex-m-rt's entry to it), the
/// timing probe and its SysTick handler, the trace reader.
fn is_harness(name: &str) -> bool {
    name.contains("decision_loop::") || name == "main" || name == "SysTick"
}

/// How LLVM's machine outliner names the sequences it outlines.
const OUTLINED: &str = "OUTLINED_FUNCTION_";

/// Whose code a function is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Part {
    Controller,
    /// A runtime routine that only the controller's code calls.
    ControllerRuntime,
    Harness,
    Runtime,
}

/// Marks as the controller's the runtime routines reached by direct calls
/// from its functions and from no harness or other runtime function, and
/// every sequence LLVM's machine outliner took out of any of its functions
/// (an `OUTLINED_FUNCTION_n` the harness shares counts too: the controller
/// would need it alone) (`functions`: size, part and name by first address,
/// in `.text` at `text_address`).
fn claim_runtime_callees(
    functions: &mut BTreeMap<u64, (u64, Part, String)>,
    text: &[u8],
    text_address: u64,
) {
    // A function whose bytes are not all in `.text` calls nothing we read.
    let callees = |start: u64, size: u64| {
        let from = usize::try_from(start.checked_sub(text_address)?).ok()?;
        let code = text.get(from..from.checked_add(usize::try_from(size).ok()?)?)?;
        Some(crate::report::thumb_calls::branch_targets(code, start))
    };
    let mut callers: BTreeMap<u64, Vec<u64>> = BTreeMap::new();
    for (start, (size, _, _)) in functions.iter() {
        for target in callees(*start, *size).unwrap_or_default() {
            if target != *start && functions.contains_key(&target) {
                callers.entry(target).or_default().push(*start);
            }
        }
    }
    let is_controllers = |functions: &BTreeMap<u64, (u64, Part, String)>, f: &u64| {
        functions
            .get(f)
            .is_some_and(|(_, part, _)| matches!(part, Part::Controller | Part::ControllerRuntime))
    };
    // The routines the controller calls, then those only they call, and so
    // on (each pass claims at least one, or ends).
    loop {
        let claimed: Vec<u64> = functions
            .iter()
            .filter(|(start, (_, part, name))| {
                let by_controller = |caller: &u64| is_controllers(functions, caller);
                *part == Part::Runtime
                    && callers.get(start).is_some_and(|from| {
                        if name.starts_with(OUTLINED) {
                            from.iter().any(by_controller)
                        } else {
                            from.iter().all(by_controller)
                        }
                    })
            })
            .map(|(start, _)| *start)
            .collect();
        if claimed.is_empty() {
            break;
        }
        for start in claimed {
            if let Some(f) = functions.get_mut(&start) {
                f.1 = Part::ControllerRuntime;
            }
        }
    }
}

/// The sizes of an image's flash and RAM sections, by name.
pub fn section_sizes(file: &object::File) -> BTreeMap<String, u64> {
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
    sections
}

/// Flash (vector table, code, constants, initialised data) and static RAM
/// (data, bss, uninit) of an image, bytes.
pub fn footprint(elf: &[u8]) -> Result<(u64, u64)> {
    let file = object::File::parse(elf).context("not an ELF file")?;
    let sections = section_sizes(&file);
    let get = |k: &str| sections.get(k).copied().unwrap_or(0);
    Ok((
        get(".vector_table") + get(".text") + get(".rodata") + get(".data"),
        get(".data") + get(".bss") + get(".uninit"),
    ))
}

/// Reads the image's sections and symbols.
pub fn size_report(
    elf: &[u8],
    kv: &BTreeMap<String, String>,
    model_bytes: u64,
) -> Result<SizeReport> {
    let file = object::File::parse(elf).context("not an ELF file")?;
    let sections = section_sizes(&file);
    let text = file.section_by_name(".text").context("no .text")?;
    let text_data = text.data().context("cannot read .text")?;
    let mut trace = 0;
    // Each function once, by its first address (aliases share one).
    let mut functions: BTreeMap<u64, (u64, Part, String)> = BTreeMap::new();
    for sym in file.symbols() {
        let name = format!("{:#}", rustc_demangle::demangle(sym.name().unwrap_or("")));
        if sym.kind() == SymbolKind::Data && name.contains("TRACE_OBSERVATIONS") {
            trace += sym.size();
        }
        // `$t` and `$d` are ARM mapping symbols (where code and literal
        // pools begin), not functions.
        if sym.kind() != SymbolKind::Text
            || sym.section_index() != Some(text.index())
            || name.starts_with('$')
        {
            continue;
        }
        // A function of no controller crate (core's generic code, a C-named
        // builtin) is the runtime's unless only the controller calls it.
        let part = if is_harness(&name) {
            Part::Harness
        } else if is_runtime(&name) || group(&name) == "other" {
            Part::Runtime
        } else {
            Part::Controller
        };
        // Of aliases (`__aeabi_memcpy4` and its body), the one with a size.
        let entry = functions
            .entry(sym.address() & !1)
            .or_insert((sym.size(), part, name.clone()));
        if sym.size() > entry.0 {
            *entry = (sym.size(), part, name);
        }
    }
    claim_runtime_callees(&mut functions, text_data, text.address());
    let (mut controller, mut harness, mut runtime) = (0, 0, 0);
    let mut groups = BTreeMap::new();
    for (size, part, name) in functions.values() {
        match part {
            Part::Harness => harness += size,
            Part::Runtime => runtime += size,
            Part::Controller | Part::ControllerRuntime => {
                controller += size;
                let g = if *part == Part::Controller {
                    group(name)
                } else {
                    "runtime routines only it calls (memory fills and compares, float conversions, core's generic code) and sequences outlined from it"
                };
                *groups.entry(g.to_string()).or_insert(0) += size;
            }
        }
    }
    let get = |k: &str| sections.get(k).copied().unwrap_or(0);
    let text = get(".text");
    let num = |k: &str| printed::<u64>(kv, k);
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
        workspace_bytes: num("workspace_bytes")?,
        stack_peak_bytes: stack,
        stack_peak_by_phase: kv
            .iter()
            .filter_map(|(k, v)| {
                let phase = k.strip_prefix("stack_peak_")?.strip_suffix("_bytes")?;
                Some((phase.to_string(), v.parse().ok()?))
            })
            .collect(),
        ram_bytes: static_ram + stack,
        sections,
    })
}

/// Instruction counts from the image's output.
pub fn latency_report(kv: &BTreeMap<String, String>, host_step_us: f64) -> Result<LatencyReport> {
    let num = |k: &str| printed::<f64>(kv, k);
    let per_tick = num("calibration_instructions")? / num("calibration_ticks")?;
    let empty = num("empty_ticks")?;
    let steps = num("steps")?;
    let forwards = num("forwards")?;
    let step_ticks = num("step_ticks")?;
    let per_step = (step_ticks / steps - empty) * per_tick;
    let recovery_steps = num("recovery_steps")?;
    let recovery_ticks = num("recovery_step_ticks")?;
    let per_network_step =
        ((step_ticks - recovery_ticks) / (steps - recovery_steps).max(1.0) - empty) * per_tick;
    let per_recovery_step =
        (recovery_steps > 0.0).then(|| (recovery_ticks / recovery_steps - empty) * per_tick);
    let max_step = (num("step_ticks_max")? - empty) * per_tick;
    let full_plan = (num("full_plan_ticks")? - empty) * per_tick;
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
        instructions_per_network_step: per_network_step,
        instructions_per_recovery_step: per_recovery_step,
        recovery_steps: recovery_steps as u64,
        instructions_max_step: max_step,
        instructions_full_plan: full_plan,
        full_plan_states: num("full_plan_states")? as u64,
        instructions_per_forward: per_forward,
        macs_per_forward: macs,
        instructions_per_mac: per_forward / macs as f64,
        stages,
        instructions_per_load: (num("load_ticks")? - empty) * per_tick,
        steps: steps as u64,
        host_step_us,
    })
}

/// The number the image printed as `k`.
fn printed<T: std::str::FromStr>(kv: &BTreeMap<String, String>, k: &str) -> Result<T>
where
    T::Err: std::error::Error + Send + Sync + 'static,
{
    kv.get(k)
        .ok_or_else(|| anyhow!("the image did not print {k}"))?
        .parse()
        .with_context(|| format!("{k} is not a number"))
}

/// `key: value` lines of the image's output.
pub fn parse_output(text: &str) -> BTreeMap<String, String> {
    text.lines()
        .filter_map(|l| l.split_once(": "))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect()
}

/// Builds `bin` of the Cortex-M4 crate (profile `firmware`), with `env` set.
pub fn build_image(root: &Path, bin: &str, env: &[(&str, &Path)]) -> Result<()> {
    let mut cargo = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    cargo.current_dir(root);
    for (k, v) in env {
        cargo.env(k, v);
    }
    let status = cargo
        .args([
            "build",
            "-q",
            "-p",
            "firmware-m4",
            "--profile",
            "firmware",
            "--target",
            "thumbv7em-none-eabihf",
            "--bin",
            bin,
        ])
        .status()
        .context("cannot run cargo")?;
    if !status.success() {
        bail!("building the Cortex-M4 image `{bin}` failed");
    }
    Ok(())
}

/// Builds the image, runs it under QEMU with `-icount shift=0`, and returns
/// the ELF bytes and the image's output.
pub fn build_and_run(root: &Path) -> Result<(Vec<u8>, String)> {
    build_image(root, "decision-loop", &[])?;
    let (elf, text, ok) = run_image(root)?;
    if !ok {
        bail!("the image failed under QEMU:\n{text}");
    }
    // Kept beside the keyed image (signature_report) for tests/run.
    let dir = root.join("target/model-signature");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let kept = dir.join("decision-loop-unkeyed");
    std::fs::write(&kept, &elf).with_context(|| format!("cannot write {}", kept.display()))?;
    Ok((elf, text))
}

/// Runs the decision-loop image as built under QEMU with `-icount
/// shift=0`: its ELF bytes, its output and whether it exited with success.
fn run_image(root: &Path) -> Result<(Vec<u8>, String, bool)> {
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
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    Ok((elf, text, out.status.success()))
}

/// What a signed model costs on the Cortex-M4: the decision-loop image
/// built with a model public key (`TFDQ_MODEL_KEY`) and the shipped model
/// signed with it, and the same image given the unsigned model.
#[derive(Clone, Debug, Serialize)]
pub struct SignatureReport {
    /// Instructions of `model_signature::verify` on the signed model.
    pub verify_instructions: f64,
    /// Flash the keyed image takes beyond the image without a key, less
    /// the signature trailer's bytes: the verifier's code and constants,
    /// and the report of a refused model with `ModelError`'s texts (an
    /// image without a key refuses nothing, so it links neither).
    pub verify_flash_bytes: i64,
    /// Peak stack of the keyed image while it verifies (before the
    /// controller exists; from the top of RAM, the run's frames included).
    pub verify_stack_peak_bytes: u64,
    /// What the keyed image printed, given the unsigned model.
    pub unsigned_refusal: String,
}

/// Seed of the key the report signs with: fixed, so that every report
/// measures the same signature (the verifier's work varies with its
/// digits).
const MEASUREMENT_KEY_SEED: [u8; 32] = [0x5E; 32];

/// Builds and runs the keyed images of [`SignatureReport`]; `unkeyed_flash`
/// is the flash of the image without a key. Files go to
/// `target/model-signature/`.
pub fn signature_report(root: &Path, unkeyed_flash: u64) -> Result<SignatureReport> {
    use firmware_core::model_signature::TRAILER_LEN;
    let dir = root.join("target/model-signature");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let key = ed25519_dalek::SigningKey::from_bytes(&MEASUREMENT_KEY_SEED);
    let public = dir.join("measurement.pub");
    std::fs::write(&public, key.verifying_key().to_bytes())
        .with_context(|| format!("cannot write {}", public.display()))?;
    let shipped = root.join("models/tfddqn.tfdq");
    let model =
        std::fs::read(&shipped).with_context(|| format!("cannot read {}", shipped.display()))?;
    let signed = dir.join("signed.tfdq");
    std::fs::write(&signed, crate::policy::model_keys::sign(&model, &key)?)
        .with_context(|| format!("cannot write {}", signed.display()))?;

    build_image(
        root,
        "decision-loop",
        &[("TFDQ_MODEL", &signed), ("TFDQ_MODEL_KEY", &public)],
    )?;
    let (elf, text, ok) = run_image(root)?;
    if !ok {
        bail!("the keyed image failed under QEMU on the signed model:\n{text}");
    }
    let kv = parse_output(&text);
    let num = |k: &str| printed::<f64>(&kv, k);
    let per_tick = num("calibration_instructions")? / num("calibration_ticks")?;
    let verify_instructions = (num("verify_ticks")? - num("empty_ticks")?) * per_tick;
    let (keyed_flash, _) = footprint(&elf)?;
    // Kept for tests/run's list of the images' panic call sites.
    let kept = dir.join("decision-loop-keyed");
    std::fs::write(&kept, &elf).with_context(|| format!("cannot write {}", kept.display()))?;

    build_image(
        root,
        "decision-loop",
        &[("TFDQ_MODEL", &shipped), ("TFDQ_MODEL_KEY", &public)],
    )?;
    let (_, text, ok) = run_image(root)?;
    let refusal = text
        .lines()
        .find(|l| l.contains("refused"))
        .map(str::trim)
        .filter(|_| !ok);
    let Some(refusal) = refusal else {
        bail!("the keyed image did not refuse the unsigned model:\n{text}");
    };
    Ok(SignatureReport {
        verify_instructions,
        verify_flash_bytes: keyed_flash as i64 - unkeyed_flash as i64 - TRAILER_LEN as i64,
        verify_stack_peak_bytes: num("stack_peak_verify_bytes")? as u64,
        unsigned_refusal: refusal.trim_start_matches("error: ").to_string(),
    })
}

/// Decisions timed on the host, per run.
pub const HOST_STEPS: u32 = 5000;
/// Runs of [`HOST_STEPS`] decisions; the fastest is reported.
pub const HOST_RUNS: u32 = 7;

/// Host time of a `Controller::step`, µs: the shipped model, the default
/// configuration, three buildings, a target driving along a road,
/// [`HOST_STEPS`] decisions with the UAV flying each setpoint. The same
/// flight is timed [`HOST_RUNS`] times and the fastest run's mean kept:
/// on a shared machine the slower runs measure the other work too (one
/// run varied from 27 to 36 µs between reports).
pub fn host_step_us(model: &[u8]) -> Result<f64> {
    let mut fastest = f64::INFINITY;
    for _ in 0..HOST_RUNS {
        fastest = fastest.min(one_host_run(model)?);
    }
    Ok(fastest)
}

/// One timed run of [`host_step_us`].
fn one_host_run(model: &[u8]) -> Result<f64> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::thumb_calls::encode;

    #[test]
    fn a_runtime_routine_is_the_controllers_only_when_nothing_else_calls_it() {
        // Eight bytes a function, two call slots each (a `nop` pair where
        // there is no call): the controller's A calls R1 and R4, the
        // harness's H calls R2 and R4, R1 calls R3, R2 calls R5; an outlined
        // sequence O is called by R1 and by the harness's H2, another, P, by
        // H2 alone.
        const NOPS: [u8; 4] = [0x00, 0xBF, 0x00, 0xBF];
        let base = 0x0800_0000u64;
        let at = |i: u64| base + 8 * i;
        let layout: [(&str, Part, [Option<u64>; 2]); 10] = [
            ("A", Part::Controller, [Some(2), Some(5)]),
            ("H", Part::Harness, [Some(3), Some(5)]),
            ("R1", Part::Runtime, [Some(4), Some(7)]),
            ("R2", Part::Runtime, [Some(6), None]),
            ("R3", Part::Runtime, [None, None]),
            ("R4", Part::Runtime, [None, None]),
            ("R5", Part::Runtime, [None, None]),
            ("OUTLINED_FUNCTION_0", Part::Runtime, [None, None]),
            ("OUTLINED_FUNCTION_1", Part::Runtime, [None, None]),
            ("H2", Part::Harness, [Some(7), Some(8)]),
        ];
        let mut text = Vec::new();
        let mut functions = BTreeMap::new();
        for (i, (name, part, calls)) in layout.iter().enumerate() {
            let start = at(i as u64);
            for (slot, call) in calls.iter().enumerate() {
                let from = start + 4 * slot as u64;
                text.extend(call.map_or(NOPS, |to| encode(from, at(to), true)));
            }
            functions.insert(start, (8, *part, name.to_string()));
        }
        claim_runtime_callees(&mut functions, &text, base);
        let claimed: Vec<&str> = functions
            .values()
            .filter(|(_, part, _)| *part == Part::ControllerRuntime)
            .map(|(_, _, name)| name.as_str())
            .collect();
        assert_eq!(claimed, ["R1", "R3", "OUTLINED_FUNCTION_0"]);
    }
}
