//! The command line end to end: a tiny evaluation and render write their
//! files; a bad configuration fails with the field named and writes nothing.

use std::path::{Path, PathBuf};
use std::process::Command;

fn sim_host() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sim-host"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sim-host-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn eval_writes_tables_json_and_trajectories() {
    let out = scratch("eval");
    let status = sim_host()
        .args([
            "eval",
            "--policy",
            "vision,pursuit",
            "--obstacles",
            "3",
            "--episodes",
            "2",
        ])
        .args(["--seed", "1,2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    for heading in [
        "Generalized",
        "Success-based",
        "Error-based",
        "Computation-based",
    ] {
        assert!(table.contains(heading), "{table}");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json.as_array().unwrap().len(), 2);
    assert_eq!(json[1]["summary"]["dis"]["n"], 4, "2 episodes × 2 seeds");
    let episodes = std::fs::read_to_string(out.join("pursuit_n3_w2/episodes.csv")).unwrap();
    assert_eq!(episodes.lines().count(), 5, "header and four episodes");
    let trajectory = out.join("pursuit_n3_w2/trajectories/seed2_ep1.csv");
    assert_eq!(
        std::fs::read_to_string(trajectory).unwrap().lines().count(),
        502
    );
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn render_writes_a_png() {
    let out = scratch("render");
    let png = out.join("t.png");
    let status = sim_host()
        .args(["render", "--policy", "vision", "--episode", "1", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    // A file's own directory is created, nothing above it.
    let deep = out.join("missing/dir/t.png");
    for command in [
        vec!["render", "--policy", "vision", "--out"],
        vec!["export", "--run", "runs/none", "--out"],
    ] {
        let r = sim_host().args(&command).arg(&deep).output().unwrap();
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{command:?}: {stderr}");
        assert!(stderr.contains("missing does not exist"), "{stderr}");
        assert!(!out.join("missing").exists(), "{command:?}");
    }
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn a_bad_config_names_the_field_and_writes_nothing() {
    let out = scratch("bad");
    std::fs::create_dir_all(&out).unwrap();
    let config = out.join("bad.toml");
    std::fs::write(&config, "[vehicle]\nh_min_m = 5.0\nh_max_m = 2.0\n").unwrap();
    let result = sim_host()
        .args(["eval", "--episodes", "1", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(out.join("results"))
        .output()
        .unwrap();
    assert!(!result.status.success());
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(
        stderr.contains("vehicle.h_max_m = 2 is out of range: allowed (5, 1000]"),
        "{stderr}"
    );
    assert!(!out.join("results").exists());
    let unknown = sim_host()
        .args(["eval", "--policy", "dqn?", "--out"])
        .arg(out.join("r2"))
        .output()
        .unwrap();
    assert!(!unknown.status.success());
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("unknown policy"));
    assert!(!out.join("r2").exists());
    std::fs::remove_dir_all(&out).unwrap();
}

/// `fly`'s refusals come before anything connects or flies: one line,
/// `error: …`, exit 1, and no banner.
#[test]
fn fly_refuses_bad_input_in_one_line_before_flying() {
    let out = scratch("fly");
    std::fs::create_dir_all(&out).unwrap();
    let bad_model = out.join("bad.tfdq");
    std::fs::write(&bad_model, b"not a model").unwrap();
    let blocker = out.join("a-file");
    std::fs::write(&blocker, b"").unwrap();
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/tfddqn.tfdq");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec!["--model".into(), bad_model.display().to_string()],
            "invalid model",
        ),
        (
            vec![
                "--model".into(),
                model.into(),
                "--out".into(),
                blocker.join("sub").display().to_string(),
            ],
            "cannot create",
        ),
        (
            vec![
                "--model".into(),
                model.into(),
                "--vehicle".into(),
                "1:0".into(),
            ],
            "--vehicle \"1:0\": the component id must be 1..=255",
        ),
        (
            vec![
                "--model".into(),
                model.into(),
                "--target-sysid".into(),
                "1".into(),
            ],
            "the target must be a system other than the vehicle",
        ),
        (
            vec![
                "--model".into(),
                model.into(),
                "--target-timeout-s".into(),
                "NaN".into(),
            ],
            "--target-timeout-s NaN: expected seconds in 0.5..=600",
        ),
        (
            vec![
                "--model".into(),
                model.into(),
                "--signing-key".into(),
                bad_model.display().to_string(),
            ],
            "a signing key is 32 raw bytes or 64 hex digits, not 11 bytes",
        ),
        (
            vec![
                "--config".into(),
                concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/randomized.toml").into(),
            ],
            "fly flies one world: drop the [randomize] section",
        ),
        (
            vec![
                "--model".into(),
                model.into(),
                "--connect".into(),
                "udpin:127.0.0.1:0".into(),
            ],
            "fly --connect: no map of the area",
        ),
        // Read with a bound, not until memory runs out.
        (
            vec!["--model".into(), "/dev/zero".into()],
            "/dev/zero: longer than the largest model the device takes (131072 bytes)",
        ),
        (
            vec![
                "--model".into(),
                model.into(),
                "--signing-key".into(),
                "/dev/zero".into(),
            ],
            "this one is longer than 256 bytes",
        ),
    ];
    for (args, expected) in cases {
        let result = sim_host().arg("fly").args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert_eq!(result.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{args:?}: {stderr}");
        assert!(stderr.starts_with("error: "), "{stderr}");
        assert!(!stderr.contains("flying"), "{stderr}");
    }
    // Outside the repository the default model is not there: the line says
    // where it looked and what to pass.
    let result = sim_host().arg("fly").current_dir(&out).output().unwrap();
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.starts_with(&format!(
            "error: cannot read models/tfddqn.tfdq (looked in {}: run from the repository's root, or give --model PATH)",
            out.display()
        )),
        "{stderr}"
    );
    std::fs::remove_dir_all(&out).unwrap();
}

/// A newcomer running a report command at the repository's root does not
/// overwrite the committed reports: every one writes into `runs/` unless
/// told `--out reports/...`.
#[test]
fn report_commands_write_into_runs_by_default() {
    for (command, default) in [
        ("probe", "runs/probe"),
        ("bound", "runs/bound"),
        ("paper", "runs/paper"),
        ("link-faults", "runs/link-faults"),
        ("filter-check", "runs/filter-check"),
        ("device-report", "runs/device"),
        ("dynamics-report", "runs/dynamics"),
        ("identify", "runs/identify"),
    ] {
        let help = sim_host().args([command, "--help"]).output().unwrap();
        let text = String::from_utf8_lossy(&help.stdout);
        let out = text
            .split("--out <OUT>")
            .nth(1)
            .and_then(|rest| rest.split("[default: ").nth(1))
            .and_then(|rest| rest.split(']').next());
        assert_eq!(out, Some(default), "{command}: {text}");
    }
}

/// A value clap refuses is an error like any other: one `error:` line
/// without the usage text, exit 1; `--help` still prints and exits 0.
#[test]
fn refused_flags_and_values_are_one_line_and_exit_1() {
    for (args, expected) in [
        (
            vec!["dynamics-report", "--episodes", "0"],
            "error: invalid value '0' for '--episodes <EPISODES>'",
        ),
        (
            vec!["fly", "--pil", "--connect", "udpin:0.0.0.0:14540"],
            "error: the argument '--pil' cannot be used with '--connect <CONNECT>'",
        ),
        (
            vec!["fly", "--target-sysid", "256"],
            "error: invalid value '256' for '--target-sysid",
        ),
        (
            vec!["fly", "--on-end", "bogus"],
            "error: invalid value 'bogus' for '--on-end",
        ),
        (
            vec!["fly", "--bogus"],
            "error: unexpected argument '--bogus' found",
        ),
        (
            vec!["no-such-command"],
            "error: unrecognized subcommand 'no-such-command'",
        ),
    ] {
        let r = sim_host().args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{args:?}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{args:?}: {stderr}");
        assert!(stderr.starts_with(expected), "{args:?}: {stderr}");
    }
    let help = sim_host().args(["fly", "--help"]).output().unwrap();
    assert_eq!(help.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&help.stdout).contains("--connect"));
}

/// A link that cannot open leaves nothing behind, and its error says each
/// cause once; negative numbers are values, so a bad one is refused by the
/// range check, in one line.
#[test]
fn a_link_that_cannot_open_leaves_nothing_and_negative_numbers_parse() {
    let out = scratch("busy");
    let busy = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = busy.local_addr().unwrap().port();
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/tfddqn.tfdq");
    let result = sim_host()
        .args(["fly", "--no-map", "--model", model, "--connect"])
        .arg(format!("udpin:127.0.0.1:{port}"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(1), "{stderr}");
    let error = stderr.lines().last().unwrap_or_default();
    assert!(
        error.starts_with(&format!("error: cannot open udpin:127.0.0.1:{port}: ")),
        "{stderr}"
    );
    let cause = error.rsplit(": ").next().unwrap_or_default();
    assert_eq!(error.matches(cause).count(), 1, "{stderr}");
    assert!(!out.exists(), "{} was left behind", out.display());
    drop(busy);

    for args in [
        vec!["eval", "--wind", "-3", "--episodes", "1"],
        vec!["fly", "--wind", "-3"],
    ] {
        let result = sim_host()
            .args(&args)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert_eq!(result.status.code(), Some(1), "{args:?}: {stderr}");
        assert_eq!(
            stderr.trim(),
            "error: wind.strength = -3 is out of range: allowed [0, 100]",
            "{args:?}"
        );
        assert!(!out.exists(), "{args:?}");
    }
}

/// `train --resume` continues with what the run saved and refuses flags
/// that would change it.
#[test]
fn resume_takes_the_saved_run_and_refuses_other_flags() {
    let out = scratch("resume");
    std::fs::create_dir_all(&out).unwrap();
    let config = out.join("short.toml");
    std::fs::write(&config, "[episode]\nmax_steps = 30\n").unwrap();
    let run = out.join("run");
    let train = |extra: &[&str]| {
        sim_host()
            .args(["train", "--eval-episodes", "1", "--out"])
            .arg(&run)
            .args(extra)
            .output()
            .unwrap()
    };
    let config_arg = config.to_string_lossy().to_string();
    let first = train(&[
        "--config",
        &config_arg,
        "--algo",
        "dqn",
        "--episodes",
        "1",
        "--learning-starts",
        "10",
    ]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let conflicting = train(&[
        "--resume",
        "--episodes",
        "2",
        "--algo",
        "ddqn",
        "--obstacles",
        "5",
    ]);
    assert!(!conflicting.status.success());
    let stderr = String::from_utf8_lossy(&conflicting.stderr);
    assert!(stderr.contains("drop --obstacles, --algo"), "{stderr}");
    let resumed = train(&["--resume", "--episodes", "2"]);
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    let checkpoint = std::fs::read_to_string(run.join("checkpoint.json")).unwrap();
    assert!(checkpoint.contains("\"episodes_done\": 2"), "{checkpoint}");
    assert!(checkpoint.contains("\"algo\": \"dqn\""), "{checkpoint}");
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("max_steps = 30"), "{config}");
    std::fs::remove_dir_all(&out).unwrap();
}

/// A sweep plans, refuses a cell before the cell it starts from, runs the
/// rest two at a time, continues a stopped cell, and reports across seeds.
#[test]
fn a_sweep_runs_its_cells_in_order_and_reports_across_seeds() {
    let out = scratch("sweep");
    std::fs::create_dir_all(&out).unwrap();
    let config = out.join("short.toml");
    std::fs::write(&config, "[episode]\nmax_steps = 20\n").unwrap();
    let dir = out.join("sweep");
    let run = |args: &[&str]| sim_host().args(args).output().unwrap();
    let (dir_arg, config_arg) = (
        dir.to_string_lossy().to_string(),
        config.to_string_lossy().to_string(),
    );
    let plan = run(&[
        "sweep",
        "plan",
        "--out",
        &dir_arg,
        "--seeds",
        "1,2",
        "--episodes",
        "1",
        "--curriculum-episodes",
        "1",
        "--eval-episodes",
        "2",
        "--config",
        &config_arg,
    ]);
    assert!(
        plan.status.success(),
        "{}",
        String::from_utf8_lossy(&plan.stderr)
    );
    let manifest = dir.join("manifest.json");
    let manifest_arg = manifest.to_string_lossy().to_string();
    let text = std::fs::read_to_string(&manifest).unwrap();
    assert_eq!(text.matches("\"group\"").count(), 22, "11 cells per seed");
    // Cell 6 is the curriculum 3→5 of seed 1, from cell 3 (TF-DDQN n = 3).
    let early = run(&["sweep", "run", "--manifest", &manifest_arg, "--cell", "6"]);
    assert!(!early.status.success());
    let stderr = String::from_utf8_lossy(&early.stderr);
    assert!(stderr.contains("waits for cell 3 (ddqn_n3_s1)"), "{stderr}");
    // A cell stopped after training, before its evaluation, continues.
    let one = run(&["sweep", "run", "--manifest", &manifest_arg, "--cell", "0"]);
    assert!(
        one.status.success(),
        "{}",
        String::from_utf8_lossy(&one.stderr)
    );
    std::fs::remove_file(dir.join("dqn_n3_s1/eval/summary.json")).unwrap();
    let all = run(&["sweep", "run", "--manifest", &manifest_arg, "--jobs", "2"]);
    let stdout = String::from_utf8_lossy(&all.stdout);
    assert!(
        all.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&all.stderr)
    );
    assert!(stdout.contains("22 of 22 cells to run"), "{stdout}");
    let again = run(&["sweep", "run", "--manifest", &manifest_arg, "--jobs", "2"]);
    assert!(String::from_utf8_lossy(&again.stdout).contains("0 of 22 cells to run"));
    let report = run(&["sweep", "report", "--manifest", &manifest_arg]);
    assert!(
        report.status.success(),
        "{}",
        String::from_utf8_lossy(&report.stderr)
    );
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.contains("22 of 22 cells finished"), "{md}");
    assert!(md.contains("| curriculum_3to5 | 1, 2 |"), "{md}");
    std::fs::remove_dir_all(&out).unwrap();
}

/// `eval` refuses counts it cannot run and settings that build no world,
/// before it writes anything.
#[test]
fn eval_refuses_bad_counts_and_unbuildable_cells_before_writing() {
    let out = scratch("bounds");
    std::fs::create_dir_all(&out).unwrap();
    let results = out.join("results");
    for episodes in ["0", "18446744073709551615", "100000000000"] {
        let r = sim_host()
            .args(["eval", "--episodes", episodes, "--out"])
            .arg(&results)
            .output()
            .unwrap();
        assert_eq!(r.status.code(), Some(1), "--episodes {episodes}");
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(
            stderr.contains("--episodes must lie in 1..=1000000"),
            "{stderr}"
        );
        assert!(!results.exists());
    }
    let config = out.join("wide.toml");
    std::fs::write(
        &config,
        "[world]\nobstacle_radius_min_m = 12.0\nobstacle_radius_max_m = 12.0\n\
         [roads]\nspacing_m = 50.0\n",
    )
    .unwrap();
    let r = sim_host()
        .args(["eval", "--episodes", "1", "--obstacles", "3,16", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&results)
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(stderr.contains("16 obstacles"), "{stderr}");
    assert!(!results.exists(), "nothing written for the cell that fits");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn probe_writes_its_table_and_refuses_bad_policies_before_writing() {
    let out = scratch("probe");
    let config = out.join("short.toml");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(&config, "[episode]\nmax_steps = 20\n").unwrap();
    let results = out.join("results");
    for (policy, says) in [
        ("a=pursuit,a=vision", "the label \"a\" is given twice"),
        ("missing.tfdq", "cannot read missing.tfdq"),
    ] {
        let r = sim_host()
            .args(["probe", "--episodes", "1", "--policy", policy, "--config"])
            .arg(&config)
            .arg("--out")
            .arg(&results)
            .output()
            .unwrap();
        assert_eq!(r.status.code(), Some(1), "{policy}");
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(stderr.contains(says), "{stderr}");
        assert!(!results.exists());
    }
    let r = sim_host()
        .args([
            "probe",
            "--episodes",
            "1",
            "--policy",
            "pursuit,vision",
            "--config",
        ])
        .arg(&config)
        .arg("--out")
        .arg(&results)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let table = std::fs::read_to_string(results.join("probe.md")).unwrap();
    assert!(table.contains("| setting | pursuit | vision |"), "{table}");
    assert!(
        table.contains("| FOV 15° |") && table.contains("Goals for pursuit"),
        "{table}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(results.join("probe.json")).unwrap())
            .unwrap();
    assert_eq!(
        json.as_array().unwrap().len(),
        2 * 20,
        "two policies × 20 cells"
    );
    assert!(results.join("probe.png").exists());
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn bound_refuses_bad_counts_and_lies_above_pursuit_in_every_cell() {
    let out = scratch("bound");
    let config = out.join("short.toml");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(&config, "[episode]\nmax_steps = 20\n").unwrap();
    let results = out.join("results");
    for (flag, value, says) in [
        ("--episodes", "0", "--episodes must lie in 1..=100000"),
        ("--threads", "0", "--threads must be at least 1"),
    ] {
        let r = sim_host()
            .args(["bound", flag, value, "--config"])
            .arg(&config)
            .arg("--out")
            .arg(&results)
            .output()
            .unwrap();
        assert_eq!(r.status.code(), Some(1), "{flag}");
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(stderr.contains(says), "{stderr}");
        assert!(!results.exists());
    }
    for args in [
        &["bound", "--episodes", "2", "--threads", "2"][..],
        &["probe", "--episodes", "2", "--policy", "pursuit"][..],
    ] {
        let r = sim_host()
            .args(args)
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(&results)
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    }
    let read = |name: &str| -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(results.join(name)).unwrap();
        serde_json::from_str::<serde_json::Value>(&text)
            .unwrap()
            .as_array()
            .unwrap()
            .clone()
    };
    let (bounds, pursuit) = (read("bound.json"), read("probe.json"));
    assert_eq!(bounds.len(), 16);
    for (bound, flown) in bounds.iter().zip(&pursuit) {
        assert_eq!(bound["cell"], flown["cell"]);
        let mean = |v: &serde_json::Value| v["time_pct"]["mean"].as_f64().unwrap();
        assert!(mean(bound) >= mean(flown), "{bound} below {flown}");
    }
    let table = std::fs::read_to_string(results.join("bound.md")).unwrap();
    assert!(table.contains("| FOV 15° |"), "{table}");
    std::fs::remove_dir_all(&out).unwrap();
}

/// Bad configurations fail with one short line naming the field, exit 1,
/// and write nothing.
#[test]
fn bad_configs_fail_in_one_short_line_and_write_nothing() {
    let out = scratch("configs");
    std::fs::create_dir_all(&out).unwrap();
    let huge_key = format!("[world]\n{} = 1\n", "k".repeat(10 << 20));
    let cases: [(&str, &str); 3] = [
        ("[vehicle]\nstep_m = 1e-45\n", "allowed [0.01, 100]"),
        (
            "[[obstacles]]\nx = 1.0\ny = 1.0\nradius = -1.0\nheight = 3.0\n",
            "obstacles[0].radius = -1 is out of range: allowed (0, 1000]",
        ),
        (&huge_key, "more characters"),
    ];
    for (i, (toml, expected)) in cases.iter().enumerate() {
        let config = out.join(format!("c{i}.toml"));
        std::fs::write(&config, toml).unwrap();
        let results = out.join(format!("r{i}"));
        let r = sim_host()
            .args(["eval", "--episodes", "1", "--config"])
            .arg(&config)
            .arg("--out")
            .arg(&results)
            .output()
            .unwrap();
        assert_eq!(r.status.code(), Some(1), "case {i}");
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(
            stderr.contains(expected),
            "case {i}: {}",
            &stderr[..stderr.len().min(300)]
        );
        assert_eq!(stderr.lines().count(), 1, "case {i}: one line");
        assert!(stderr.len() < 2000, "case {i}: {} bytes", stderr.len());
        assert!(!results.exists(), "case {i}");
    }
    std::fs::remove_dir_all(&out).unwrap();
}

/// Output folders are named by a short policy name, and the help says what
/// each command takes and where `fly` writes by default.
#[test]
fn folders_by_short_policy_name_and_help_that_says_what_it_takes() {
    let out = scratch("names");
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/tfddqn.tfdq");
    let r = sim_host()
        .args(["eval", "--episodes", "1", "--policy"])
        .arg(format!("random,{}", model.display()))
        .arg("--no-trajectories")
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(out.join("random_n3_w2/episodes.csv").exists());
    assert!(out.join("tfddqn_n3_w2/episodes.csv").exists());
    let help = |command: &str| {
        let r = sim_host().args([command, "--help"]).output().unwrap();
        String::from_utf8_lossy(&r.stdout).to_string()
    };
    let eval = help("eval");
    assert!(eval.contains(".tfdq") && eval.contains("random"), "{eval}");
    assert!(!help("train").contains("eval: a list runs each"));
    let all = sim_host().args(["train", "--help-all"]).output().unwrap();
    assert!(String::from_utf8_lossy(&all.stdout).contains("eval: a list runs each"));
    assert!(help("fly").contains("[default: runs/flight]"));
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn fly_pil_refuses_what_the_image_cannot_fly() {
    // The image links the shipped model and flies the SITL vehicle in real time.
    let conflict = sim_host()
        .args(["fly", "--pil", "--connect", "udpin:0.0.0.0:14540"])
        .output()
        .unwrap();
    assert_eq!(conflict.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&conflict.stderr);
    assert!(stderr.contains("--connect"), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    let speedup = sim_host()
        .args(["fly", "--pil", "--speedup", "5"])
        .output()
        .unwrap();
    assert_eq!(speedup.status.code(), Some(1));

    let out = scratch("pil-model");
    let other = out.join("other.tfdq");
    std::fs::create_dir_all(&out).unwrap();
    let mut bytes = std::fs::read(root().join("models/tfddqn.tfdq")).unwrap();
    bytes[100] ^= 1;
    std::fs::write(&other, bytes).unwrap();
    let run = sim_host()
        .current_dir(root())
        .args(["fly", "--pil", "--model"])
        .arg(&other)
        .arg("--out")
        .arg(out.join("flight"))
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("other.tfdq: invalid model"), "{stderr}");
    assert!(!out.join("flight").exists(), "nothing written");
    std::fs::remove_dir_all(&out).unwrap();
}

/// The repository's root.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The names under a help text's `Commands:` heading, but `help`.
fn subcommands(help: &str) -> Vec<String> {
    help.split("Commands:")
        .nth(1)
        .unwrap_or_default()
        .lines()
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| l.strip_prefix("  ")?.split_whitespace().next())
        .filter(|c| *c != "help")
        .map(String::from)
        .collect()
}

/// `--help` fits a screen in every command (the common options, at most 40
/// lines) and says where the rest is; `--help-all` has every option.
#[test]
fn help_is_short_everywhere_and_help_all_has_every_option() {
    let text = |args: &[&str]| {
        let r = sim_host().args(args).output().unwrap();
        assert_eq!(r.status.code(), Some(0), "{args:?}");
        String::from_utf8_lossy(&r.stdout).to_string()
    };
    let top = subcommands(&text(&["--help"]));
    assert!(top.len() >= 15, "{top:?}");
    let mut commands: Vec<Vec<String>> = vec![vec![]];
    for c in &top {
        commands.push(vec![c.clone()]);
        for sub in subcommands(&text(&[c, "--help"])) {
            commands.push(vec![c.clone(), sub]);
        }
    }
    assert!(commands.iter().any(|c| c.len() == 2), "{commands:?}");
    for command in &commands {
        let mut args: Vec<&str> = command.iter().map(String::as_str).collect();
        args.push("--help");
        let short = text(&args);
        assert!(short.lines().count() <= 40, "{args:?}: {short}");
        assert!(short.contains("--help-all"), "{args:?}: {short}");
        args.pop();
        args.push("--help-all");
        assert!(
            text(&args).lines().count() >= short.lines().count(),
            "{args:?}"
        );
    }
    let fly = text(&["fly", "--help"]);
    assert!(!fly.contains("--heartbeat-loss-s"), "{fly}");
    assert!(text(&["fly", "--help-all"]).contains("--heartbeat-loss-s"));
}

/// A reader that closes the pipe ends the command quietly (SIGPIPE, as any
/// Unix tool), never with a panic.
#[cfg(unix)]
#[test]
fn a_closed_pipe_ends_a_command_without_a_panic() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;
    for args in [vec!["config"], vec!["fly", "--help-all"]] {
        let mut child = sim_host()
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // Closed before the child has printed: its first write fails.
        drop(child.stdout.take());
        let r = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        let piped = r.status.signal() == Some(libc::SIGPIPE);
        assert!(piped || r.status.success(), "{args:?}: {:?}", r.status);
    }
}

/// A flight against an autopilot on a link (here the SITL vehicle in this
/// process, which `--connect` sees as any autopilot) is labelled with what
/// was flown: the configuration's map and step count, and no obstacle
/// count, wind, speed-up or flavour of the built-in vehicle's.
#[test]
fn a_connected_flight_is_labelled_with_the_configuration_flown() {
    use mavlink_bridge::link::endpoint::Endpoint;
    use mavlink_bridge::link::Link;
    use sim_host::sitl::vehicle::{Sitl, SitlOptions};
    use sim_host::world::env::Env;
    use sim_host::world::settings::SimConfig;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;

    let out = scratch("connect");
    std::fs::create_dir_all(&out).unwrap();
    let mut config = SimConfig::default();
    config.episode.max_steps = 30;
    let path = out.join("short.toml");
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    // A free port for the command's `udpin`; the vehicle sends to it.
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let env = Env::new(&config.validate().unwrap(), 7, 0).unwrap();
    let link = Link::open(&format!("udpout:127.0.0.1:{port}")).unwrap();
    // The tests' speed-up (tests/support.rs): PX4's 1 s offboard-loss
    // limit stays 200 ms of wall time while other tests share the cores.
    let options = SitlOptions {
        speedup: 5.0,
        ..SitlOptions::default()
    };
    let sitl = Sitl::new(env, vec![Endpoint::new(link, 1, 1)], options);
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    let vehicle = std::thread::spawn(move || sitl.run(&flag));
    let flight = out.join("flight");
    // The model flown signed, and the flight trusting its key only.
    let (signed, public) = signed_model(&out);
    let r = sim_host()
        .args(["fly", "--no-map", "--no-tlog", "--model"])
        .arg(&signed)
        .arg("--model-key")
        .arg(&public)
        .arg("--connect")
        .arg(format!("udpin:127.0.0.1:{port}"))
        .arg("--config")
        .arg(&path)
        .arg("--out")
        .arg(&flight)
        .output()
        .unwrap();
    stop.store(true, Ordering::Relaxed);
    vehicle.join().unwrap().unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    assert!(
        stderr.contains("flying 30 steps on udpin:127.0.0.1:")
            && stderr.contains("with the configuration's map (0 obstacles)"),
        "{stderr}"
    );
    let md = std::fs::read_to_string(flight.join("flight.md")).unwrap();
    assert!(
        md.starts_with("The configuration's map (0 obstacles), 30 steps"),
        "{md}"
    );
    assert!(md.contains("the autopilot on `udpin:127.0.0.1:"), "{md}");
    assert!(!md.contains("wind") && !md.contains("×"), "{md}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(flight.join("flight.json")).unwrap())
            .unwrap();
    assert!(
        json["speedup"].is_null() && json["flavour"].is_null(),
        "{json}"
    );
    assert!(json["direct"].is_null(), "{json}");
    assert_eq!(json["steps"], 30, "{json}");
    std::fs::remove_dir_all(&out).unwrap();
}

/// A key pair made by `keygen` in `dir` and the shipped model signed with
/// it by `sign-model`: the signed file and the public key file.
fn signed_model(dir: &Path) -> (PathBuf, PathBuf) {
    let key = dir.join("model.key");
    let keygen = sim_host()
        .arg("keygen")
        .arg("--out")
        .arg(&key)
        .output()
        .unwrap();
    assert!(
        keygen.status.success(),
        "{}",
        String::from_utf8_lossy(&keygen.stderr)
    );
    let signed = dir.join("signed.tfdq");
    let sign = sim_host()
        .args(["sign-model", "--model"])
        .arg(root().join("models/tfddqn.tfdq"))
        .arg("--key")
        .arg(&key)
        .arg("--out")
        .arg(&signed)
        .output()
        .unwrap();
    assert!(
        sign.status.success(),
        "{}",
        String::from_utf8_lossy(&sign.stderr)
    );
    (signed, dir.join("model.key.pub"))
}

#[test]
fn a_flight_with_a_model_key_refuses_unsigned_and_wrongly_signed_models_in_one_line() {
    let out = scratch("model-key");
    std::fs::create_dir_all(&out).unwrap();
    let (signed, public) = signed_model(&out);
    let other = out.join("other");
    std::fs::create_dir_all(&other).unwrap();
    let (other_signed, _) = signed_model(&other);
    let mut flipped = std::fs::read(&signed).unwrap();
    let last = flipped.len() - 1;
    flipped[last] ^= 1;
    let flipped_path = out.join("flipped.tfdq");
    std::fs::write(&flipped_path, flipped).unwrap();
    let shipped = root().join("models/tfddqn.tfdq");
    for (model, expected) in [
        (&shipped, "is not signed"),
        (&other_signed, "signed with another key"),
        (&flipped_path, "signed with another key"),
    ] {
        let flight = out.join("flight");
        let r = sim_host()
            .args(["fly", "--model"])
            .arg(model)
            .arg("--model-key")
            .arg(&public)
            .arg("--out")
            .arg(&flight)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains(expected), "{model:?}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
        assert!(!flight.exists(), "nothing written");
    }
    // A key is never overwritten, a model never signed over itself, and a
    // key file that is not 32 bytes is named with its length.
    let again = sim_host()
        .arg("keygen")
        .arg("--out")
        .arg(out.join("model.key"))
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&again.stderr).contains("never overwritten"));
    let over = sim_host()
        .args(["sign-model", "--model"])
        .arg(&signed)
        .arg("--key")
        .arg(out.join("model.key"))
        .arg("--out")
        .arg(&signed)
        .output()
        .unwrap();
    assert_eq!(over.status.code(), Some(1));
    let short = sim_host()
        .args(["fly", "--model-key"])
        .arg(&shipped)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&short.stderr);
    assert_eq!(short.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("32 raw bytes"), "{stderr}");
    std::fs::remove_dir_all(&out).unwrap();
}

/// `--config` is one argument with one meaning in every command that
/// builds a world: the same help line everywhere, and a bad file refused
/// the same way.
#[test]
fn config_is_the_same_argument_in_every_command_that_builds_a_world() {
    let commands: [&[&str]; 9] = [
        &["eval"],
        &["render"],
        &["train"],
        &["fly"],
        &["paper"],
        &["probe"],
        &["bound"],
        &["filter-check"],
        &["sweep", "plan"],
    ];
    let line = |args: &[&str]| {
        let mut args = args.to_vec();
        args.push("--help");
        let r = sim_host().args(&args).output().unwrap();
        let help = String::from_utf8_lossy(&r.stdout).to_string();
        let spec = "--config <CONFIG>";
        let at = help
            .find(spec)
            .unwrap_or_else(|| panic!("{args:?}: {help}"));
        // Its description: beside the flag, or on the next line.
        let mut lines = help[at + spec.len()..].lines();
        let beside = lines.next().unwrap_or_default().trim().to_string();
        if beside.is_empty() {
            lines.next().unwrap_or_default().trim().to_string()
        } else {
            beside
        }
    };
    let first = line(commands[0]);
    assert!(first.contains("TOML configuration"), "{first}");
    for command in &commands[1..] {
        assert_eq!(line(command), first, "{command:?}");
    }
    let out = scratch("config-arg");
    std::fs::create_dir_all(&out).unwrap();
    let bad = out.join("bad.toml");
    std::fs::write(&bad, "[vehicle]\nh_max_m = 2\n").unwrap();
    for command in [&["probe"][..], &["bound"], &["filter-check"], &["eval"]] {
        let r = sim_host()
            .args(command)
            .arg("--config")
            .arg(&bad)
            .arg("--out")
            .arg(out.join("never"))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{command:?}: {stderr}");
        assert!(
            stderr.contains("vehicle.h_max_m = 2 is out of range"),
            "{command:?}: {stderr}"
        );
        assert!(!out.join("never").exists(), "{command:?}");
    }
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn export_signs_with_a_key_and_refuses_a_bad_key_before_the_work() {
    let out = scratch("export-sign");
    std::fs::create_dir_all(&out).unwrap();
    let key = out.join("k");
    let keygen = sim_host()
        .arg("keygen")
        .arg("--out")
        .arg(&key)
        .output()
        .unwrap();
    assert!(keygen.status.success());
    let export = |key: &Path, model: &Path| {
        sim_host()
            .current_dir(root())
            .args(["export", "--run", "reports/training/randomized_dr", "--out"])
            .arg(model)
            .args(["--calibration-episodes", "1", "--agreement-episodes", "1"])
            .args(["--eval-episodes", "1", "--sign"])
            .arg(key)
            .output()
            .unwrap()
    };
    let model = out.join("m.tfdq");
    let r = export(&key, &model);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let bytes = std::fs::read(&model).unwrap();
    let public = sim_host::policy::model_keys::read_public_key(&out.join("k.pub")).unwrap();
    let aligned = sim_host::policy::model_bytes::ModelBytes::new(&bytes);
    sim_host::policy::model_keys::verify(aligned.as_bytes(), &public, &model).unwrap();
    let hex = sim_host::policy::model_keys::hex(&public);
    let md = std::fs::read_to_string(out.join("m.md")).unwrap();
    assert!(md.contains(&format!("Ed25519 public key `{hex}`")), "{md}");
    let json = std::fs::read_to_string(out.join("m.json")).unwrap();
    assert!(json.contains(&hex), "{json}");
    // A key that is not one: refused at once, nothing written.
    let other = out.join("other.tfdq");
    let r = export(&root().join("models/tfddqn.tfdq"), &other);
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("32 raw bytes"), "{stderr}");
    assert!(
        r.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&r.stdout)
    );
    assert!(!other.exists());
    std::fs::remove_dir_all(&out).unwrap();
}
