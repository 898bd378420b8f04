//! The command line end to end: a tiny evaluation and render write their
//! files; a bad configuration fails with the field named and writes nothing.

use std::path::PathBuf;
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
    std::fs::remove_dir_all(&out).unwrap();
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
