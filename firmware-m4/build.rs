//! Generates the parity vectors on the host and, for the Cortex-M4 build,
//! puts `memory.x` on the linker's search path.
//!
//! The inputs come from a fixed-seed ChaCha8 stream plus hand-picked edge
//! cases; the expected outputs are what firmware-core computes on the host
//! (this build script runs on the host). The image recomputes them on the
//! target and compares bit for bit.

#[path = "src/cases.rs"]
#[allow(dead_code)]
mod cases;
#[path = "src/trace.rs"]
#[allow(dead_code)]
mod trace;

use cases::{evaluate, Case, Kind, INPUT_WORDS};
use rand_chacha::rand_core::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fmt::Write as _;
use std::path::PathBuf;

/// Seed of the generated inputs: fixed, so the vectors are the same every build.
const SEED: u64 = 0x7F_DD_0E_5E;
/// Random cases per kind.
const RANDOM_CASES_PER_KIND: usize = 120;

struct Inputs {
    rng: ChaCha8Rng,
}

impl Inputs {
    fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        let unit = (self.rng.next_u32() >> 8) as f32 / (1u32 << 24) as f32;
        lo + (hi - lo) * unit
    }

    fn below(&mut self, n: u32) -> u32 {
        self.rng.next_u32() % n
    }

    fn case(&mut self, kind: Kind) -> Vec<f32> {
        match kind {
            Kind::LineOfSight => vec![
                self.uniform(-60.0, 60.0),
                self.uniform(-60.0, 60.0),
                self.uniform(0.0, 60.0),
                self.uniform(-60.0, 60.0),
                self.uniform(-60.0, 60.0),
                self.uniform(-30.0, 30.0),
                self.uniform(-30.0, 30.0),
                self.uniform(0.5, 12.0),
                self.uniform(1.0, 50.0),
            ],
            Kind::FieldOfView => vec![
                self.uniform(1.0, 80.0),
                self.below(2) as f32,
                self.uniform(-100.0, 100.0),
                self.uniform(-100.0, 100.0),
                self.uniform(0.0, 60.0),
                self.uniform(-100.0, 100.0),
                self.uniform(-100.0, 100.0),
            ],
            Kind::Collision => vec![
                self.uniform(-20.0, 20.0),
                self.uniform(-20.0, 20.0),
                self.uniform(0.0, 60.0),
                self.uniform(-10.0, 10.0),
                self.uniform(-10.0, 10.0),
                self.uniform(0.5, 12.0),
                self.uniform(1.0, 50.0),
                self.uniform(0.0, 5.0),
            ],
            Kind::Altitude => vec![
                self.uniform(0.5, 10.0),
                self.uniform(10.5, 60.0),
                (2 + self.below(31)) as f32,
                self.below(40) as f32,
                self.uniform(-10.0, 80.0),
            ],
            Kind::SafetyFilter => {
                let mut v = vec![
                    self.uniform(-10.0, 110.0),
                    self.uniform(-10.0, 110.0),
                    self.below(6) as f32,
                    self.uniform(0.0, 4.0),
                    self.uniform(1.0, 10.0),
                ];
                for _ in 0..cases::SAFETY_OBSTACLES {
                    let (x, y) = (v[0], v[1]);
                    v.extend([
                        x + self.uniform(-15.0, 15.0),
                        y + self.uniform(-15.0, 15.0),
                        self.uniform(0.5, 8.0),
                        self.uniform(1.0, 40.0),
                    ]);
                }
                v.push(self.uniform(0.0, 3.0));
                v
            }
        }
    }
}

/// Words of an input: floats as their bits, except the integer slots.
fn words(kind: Kind, values: &[f32]) -> [u32; INPUT_WORDS] {
    let integer_slots: &[usize] = match kind {
        Kind::FieldOfView => &[1],
        Kind::Altitude => &[2, 3],
        Kind::SafetyFilter => &[2],
        _ => &[],
    };
    let mut out = [0u32; INPUT_WORDS];
    for (i, v) in values.iter().enumerate() {
        out[i] = if integer_slots.contains(&i) {
            *v as u32
        } else {
            v.to_bits()
        };
    }
    out
}

/// Edge cases the paper's formulas or a careless implementation get wrong.
fn edge_cases() -> Vec<(Kind, Vec<f32>)> {
    let nan = f32::NAN;
    vec![
        // Vertical plane x_T = x_D (the paper divides by zero).
        (
            Kind::LineOfSight,
            vec![5.0, 0.0, 10.0, 5.0, 20.0, 5.0, 10.0, 2.0, 30.0],
        ),
        // Straight down, beside a tower and onto a roof.
        (
            Kind::LineOfSight,
            vec![0.0, 0.0, 10.0, 0.0, 0.0, 3.0, 0.0, 2.0, 30.0],
        ),
        (
            Kind::LineOfSight,
            vec![0.0, 0.0, 30.0, 0.0, 0.0, 0.0, 0.0, 5.0, 20.0],
        ),
        // Above a roof looking far away, and just past its edge.
        (
            Kind::LineOfSight,
            vec![0.0, 0.0, 30.0, 40.0, 0.0, 0.0, 0.0, 5.0, 20.0],
        ),
        (
            Kind::LineOfSight,
            vec![0.0, 0.0, 30.0, 6.0, 0.0, 0.0, 0.0, 5.0, 20.0],
        ),
        // Target inside an obstacle's footprint; obstacle behind the target.
        (
            Kind::LineOfSight,
            vec![30.0, 0.0, 10.0, 1.0, 0.0, 0.0, 0.0, 2.0, 5.0],
        ),
        (
            Kind::LineOfSight,
            vec![0.0, 0.0, 10.0, 20.0, 0.0, 30.0, 0.0, 2.0, 20.0],
        ),
        // UAV on the ground; rejected inputs.
        (
            Kind::LineOfSight,
            vec![-5.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 2.0, 10.0],
        ),
        (
            Kind::LineOfSight,
            vec![nan, 0.0, 10.0, 5.0, 0.0, 0.0, 0.0, 2.0, 10.0],
        ),
        (
            Kind::LineOfSight,
            vec![0.0, 0.0, 10.0, 5.0, 0.0, 0.0, 0.0, 0.0, 10.0],
        ),
        (
            Kind::FieldOfView,
            vec![45.0, 0.0, 0.0, 0.0, 20.0, 15.0, 15.0],
        ),
        (
            Kind::FieldOfView,
            vec![45.0, 1.0, 0.0, 0.0, 20.0, 15.0, 15.0],
        ),
        (
            Kind::FieldOfView,
            vec![90.0, 0.0, 0.0, 0.0, 20.0, 15.0, 15.0],
        ),
        (Kind::FieldOfView, vec![30.0, 0.0, 0.0, 0.0, -2.0, 0.0, 0.0]),
        (
            Kind::Collision,
            vec![5.0, 0.0, 20.0, 0.0, 0.0, 5.0, 20.0, 0.0],
        ),
        (
            Kind::Collision,
            vec![5.5, 0.0, 10.0, 0.0, 0.0, 5.0, 20.0, -3.0],
        ),
        (Kind::Altitude, vec![5.0, 30.0, 6.0, 200.0, nan]),
        (Kind::Altitude, vec![10.0, 10.0, 6.0, 0.0, 10.0]),
        (Kind::Altitude, vec![1.0, 60.0, 32.0, 31.0, 60.0]),
        (
            Kind::SafetyFilter,
            vec![
                50.0, 108.0, 5.0, 2.0, 5.0, 58.0, 50.0, 2.0, 40.0, 0.0, 0.0, 0.0, 0.0,
            ],
        ),
        (
            Kind::SafetyFilter,
            vec![
                50.0, 50.0, 5.0, 1.0, 5.0, 50.0, 50.0, 10.0, 24.5, 55.0, 50.0, 1.0, 100.0,
            ],
        ),
    ]
}

fn main() {
    let out_dir = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));

    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("none") {
        std::fs::copy("memory.x", out_dir.join("memory.x")).expect("copy memory.x");
        println!("cargo:rustc-link-search={}", out_dir.display());
    }
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=src/cases.rs");
    println!("cargo:rerun-if-changed=src/trace.rs");

    let mut inputs = Inputs {
        rng: ChaCha8Rng::seed_from_u64(SEED),
    };
    let mut cases: Vec<Case> = Vec::new();
    let mut push = |kind, values: &[f32]| {
        let input = words(kind, values);
        cases.push(Case {
            kind,
            input,
            expected: evaluate(kind, &input),
        });
    };
    for (kind, values) in edge_cases() {
        push(kind, &values);
    }
    for kind in [
        Kind::LineOfSight,
        Kind::FieldOfView,
        Kind::Collision,
        Kind::Altitude,
        Kind::SafetyFilter,
    ] {
        for _ in 0..RANDOM_CASES_PER_KIND {
            let values = inputs.case(kind);
            push(kind, &values);
        }
    }

    let mut src = String::new();
    writeln!(
        src,
        "/// Generated by build.rs: inputs and the host's outputs."
    )
    .unwrap();
    writeln!(src, "pub static CASES: [Case; {}] = [", cases.len()).unwrap();
    for case in &cases {
        writeln!(
            src,
            "    Case {{ kind: Kind::{:?}, input: {:?}, expected: {:?} }},",
            case.kind, case.input, case.expected
        )
        .unwrap();
    }
    writeln!(src, "];").unwrap();
    std::fs::write(out_dir.join("vectors.rs"), src).expect("write vectors.rs");
    std::fs::write(out_dir.join("trace.rs"), controller_trace()).expect("write trace.rs");
    mission_file(&out_dir);
    signing_key_file(&out_dir);
    model_key_file(&out_dir);
}

/// The model the images link: the file `TFDQ_MODEL` names (a signed copy,
/// say), else the shipped one. Its path goes to the images as
/// `TFDQ_MODEL_PATH`.
fn model_path() -> PathBuf {
    println!("cargo:rerun-if-env-changed=TFDQ_MODEL");
    let path = match std::env::var_os("TFDQ_MODEL") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(SHIPPED_MODEL),
    };
    println!("cargo:rerun-if-changed={}", path.display());
    println!("cargo:rustc-env=TFDQ_MODEL_PATH={}", path.display());
    path
}

/// The public key the images trust models from: the 32 raw bytes in the
/// file `TFDQ_MODEL_KEY` names (`sim-host keygen` writes `NAME.pub`), else
/// none (the images load unsigned models too).
fn model_key_file(out_dir: &std::path::Path) {
    key_file(out_dir, "TFDQ_MODEL_KEY", "MODEL_KEY", "model public key");
}

/// The companion image's MAVLink 2 signing key: the 32 raw bytes in the
/// file `TFDQ_SIGNING_KEY` names (what `sim-host fly --pil --signing-key`
/// writes), else none (the image does not sign).
fn signing_key_file(out_dir: &std::path::Path) {
    key_file(out_dir, "TFDQ_SIGNING_KEY", "SIGNING_KEY", "signing key");
}

/// Writes `OUT_DIR/<const, lower case>.rs` with `const NAME: Option<[u8; 32]>`:
/// the 32 raw bytes of the file the environment variable `var` names, else
/// `None`.
fn key_file(out_dir: &std::path::Path, var: &str, name: &str, what: &str) {
    println!("cargo:rerun-if-env-changed={var}");
    let key = std::env::var_os(var).map(|p| {
        let p = PathBuf::from(p);
        println!("cargo:rerun-if-changed={}", p.display());
        let bytes = std::fs::read(&p)
            .unwrap_or_else(|e| panic!("{var} names {}, which cannot be read: {e}", p.display()));
        <[u8; 32]>::try_from(bytes.as_slice()).unwrap_or_else(|_| {
            panic!(
                "{var}: a {what} is 32 raw bytes, {} has {}",
                p.display(),
                bytes.len()
            )
        })
    });
    let source = match key {
        Some(k) => format!("Some({k:?})"),
        None => "None".to_string(),
    };
    std::fs::write(
        out_dir.join(format!("{}.rs", name.to_lowercase())),
        format!("/// The {what} built in (`{var}`).\nconst {name}: Option<[u8; 32]> = {source};\n"),
    )
    .unwrap_or_else(|e| panic!("cannot write the {what}'s source: {e}"));
}

/// The companion image's mission: the file `TFDQ_MISSION` names (what
/// `sim-host fly --pil` writes for its episode), else the trace's world.
fn mission_file(out_dir: &std::path::Path) {
    println!("cargo:rerun-if-env-changed=TFDQ_MISSION");
    let path = match std::env::var_os("TFDQ_MISSION") {
        Some(p) => {
            let p = PathBuf::from(p);
            println!("cargo:rerun-if-changed={}", p.display());
            p
        }
        None => {
            let config = trace::config().expect("default config is valid");
            let altitude = config.levels().height(config.levels().count() / 2);
            let mission = firmware_core::mission::Mission::new(
                *config.config(),
                &trace::obstacles(),
                0,
                config.config().episode.max_steps,
                altitude,
                None,
            );
            let mut buf = [0u8; firmware_core::mission::MAX_MISSION_BYTES];
            let bytes = mission
                .encode(&mut buf)
                .expect("the trace's mission encodes");
            let p = out_dir.join("trace.mission");
            std::fs::write(&p, bytes).expect("write trace.mission");
            p
        }
    };
    println!("cargo:rustc-env=TFDQ_MISSION_FILE={}", path.display());
}

/// The shipped model, relative to this crate.
const SHIPPED_MODEL: &str = "../models/tfddqn.tfdq";

/// Flies the closed-loop trace with the host's controller; returns the Rust
/// source of its observations and decisions.
fn controller_trace() -> String {
    use firmware_core::controller::Controller;
    let path = model_path();
    let bytes = std::fs::read(&path)
        .unwrap_or_else(|e| panic!("cannot read the model {}: {e}", path.display()));
    // At a 4-byte boundary, as the parser needs it.
    let mut words = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
    let model = &bytemuck::cast_slice::<u32, u8>(&words)[..bytes.len()];
    let config = trace::config().expect("default config is valid");
    let mut controller = Controller::new(model, &config, trace::obstacles())
        .expect("the shipped model parses and passes its self-test");
    let mut uav = [0.0f32, 50.0, 10.0];
    let mut observations = Vec::new();
    let mut decisions = Vec::new();
    for i in 0..trace::TRACE_STEPS {
        let target_x = (4.0 * i as f32) % 100.0;
        let o: trace::ObservationWords = [
            uav[0].to_bits(),
            uav[1].to_bits(),
            uav[2].to_bits(),
            u32::from(i % 7 != 6),
            target_x.to_bits(),
            50.0f32.to_bits(),
        ];
        if i == trace::ROADS_FROM_STEP {
            controller.set_roads(trace::roads());
        }
        let d = controller.step(i as u64 * trace::STEP_MS, &trace::observation(&o));
        observations.push(o);
        decisions.push(trace::words(&d));
        if let Some(p) = d.setpoint {
            let wobble = i as f32 * 0.7;
            uav = [
                p.horizontal().x + 0.4 * wobble.sin(),
                p.horizontal().y + 0.4 * wobble.cos(),
                p.z(),
            ];
        }
    }
    let mut src = String::new();
    writeln!(
        src,
        "/// Generated by build.rs: observations of the closed-loop trace."
    )
    .unwrap();
    writeln!(
        src,
        "pub static TRACE_OBSERVATIONS: [[u32; 6]; {}] = {:?};",
        observations.len(),
        observations
    )
    .unwrap();
    writeln!(
        src,
        "/// Generated by build.rs: the host controller's decisions."
    )
    .unwrap();
    writeln!(
        src,
        "pub static TRACE_DECISIONS: [[u32; {}]; {}] = {:?};",
        trace::DECISION_WORDS,
        decisions.len(),
        decisions
    )
    .unwrap();
    src
}
