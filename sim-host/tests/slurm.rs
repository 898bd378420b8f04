//! A sweep on a real Slurm. The test starts a single-node cluster in a
//! directory of its own (munged, slurmctld and slurmd in the foreground,
//! as root, on free ports), submits a 4-cell sweep of tiny runs with one
//! curriculum cell through `sweep submit --submit`, waits for it, and checks
//! that `sweep report` writes the same bytes as after `sweep run` of the
//! same cells on this machine.
//!
//! It needs Debian's slurm-wlm and munge (`.ci/setup` installs them) and
//! root. Without them it says so and passes, unless `TF_REQUIRE_SLURM=1`
//! (`tests/run` sets it), when it fails.

use sim_host::learn::sweep::{Cell, Manifest};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn sim_host() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sim-host"))
}

fn on_path(tool: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {tool}")])
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn output(cmd: &mut Command) -> String {
    let out = cmd.output().expect("runs");
    assert!(
        out.status.success(),
        "{cmd:?}: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The daemons of the cluster, stopped and their directory removed on drop.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    daemons: Vec<Child>,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for d in self.daemons.iter_mut().rev() {
            let _ = d.kill();
            let _ = d.wait();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Cluster {
    fn start(dir: &Path) -> Cluster {
        let _ = std::fs::remove_dir_all(dir);
        for sub in ["state", "spool", "log"] {
            std::fs::create_dir_all(dir.join(sub)).unwrap();
        }
        let key: Vec<u8> = (0..1024u32)
            .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
            .collect();
        let key_path = dir.join("munge.key");
        std::fs::write(&key_path, key).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key_path, std::fs::Permissions::from_mode(0o400)).unwrap();
        let socket = dir.join("munge.sock");
        let mut cluster = Cluster {
            dir: dir.to_path_buf(),
            conf: dir.join("slurm.conf"),
            daemons: Vec::new(),
        };
        let log = |name: &str| std::fs::File::create(dir.join("log").join(name)).unwrap();
        cluster.daemons.push(
            Command::new("munged")
                .arg("--foreground")
                .arg("--force")
                .arg(format!("--socket={}", socket.display()))
                .arg(format!("--key-file={}", key_path.display()))
                .arg(format!("--pid-file={}", dir.join("munged.pid").display()))
                .arg(format!(
                    "--log-file={}",
                    dir.join("log/munged.log").display()
                ))
                .arg(format!("--seed-file={}", dir.join("munged.seed").display()))
                .stdout(log("munged.out"))
                .stderr(log("munged.err"))
                .spawn()
                .expect("munged starts"),
        );
        let host = output(&mut Command::new("hostname")).trim().to_string();
        let cpus = std::thread::available_parallelism().map_or(1, usize::from);
        let d = dir.display();
        let conf = format!(
            "ClusterName=tfddqn-test\nSlurmctldHost={host}\nSlurmUser=root\nSlurmdUser=root\n\
             AuthType=auth/munge\nAuthInfo=socket={}\nCredType=cred/munge\n\
             SlurmctldPort={}\nSlurmdPort={}\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
             SelectType=select/cons_tres\nSelectTypeParameters=CR_Core\n\
             StateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\n\
             SlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/log/slurmctld.log\nSlurmdLogFile={d}/log/slurmd.log\n\
             ReturnToService=2\nMpiDefault=none\nJobCompType=jobcomp/none\n\
             AccountingStorageType=accounting_storage/none\n\
             NodeName={host} CPUs={cpus} State=UNKNOWN\n\
             PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            socket.display(),
            free_port(),
            free_port(),
        );
        std::fs::write(&cluster.conf, conf).unwrap();
        // munged creates its socket before it serves.
        let deadline = Instant::now() + Duration::from_secs(10);
        while !socket.exists() {
            assert!(Instant::now() < deadline, "munged made no socket");
            std::thread::sleep(Duration::from_millis(100));
        }
        for daemon in ["slurmctld", "slurmd"] {
            cluster.daemons.push(
                Command::new(daemon)
                    .arg("-D")
                    .arg("-f")
                    .arg(&cluster.conf)
                    .env("SLURM_CONF", &cluster.conf)
                    .stdout(log(&format!("{daemon}.out")))
                    .stderr(log(&format!("{daemon}.err")))
                    .spawn()
                    .unwrap_or_else(|e| panic!("{daemon} starts: {e}")),
            );
        }
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let state = cluster
                .client("sinfo")
                .args(["-h", "-o", "%T"])
                .output()
                .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
                .unwrap_or_default();
            if state == "idle" {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "the node is {state:?}, not idle: {}",
                cluster.logs()
            );
            std::thread::sleep(Duration::from_millis(500));
        }
        cluster
    }

    fn client(&self, tool: &str) -> Command {
        let mut cmd = Command::new(tool);
        cmd.env("SLURM_CONF", &self.conf);
        cmd
    }

    fn logs(&self) -> String {
        let mut text = String::new();
        for name in [
            "slurmctld.log",
            "slurmd.log",
            "slurmctld.err",
            "slurmd.err",
            "munged.err",
        ] {
            let tail = std::fs::read_to_string(self.dir.join("log").join(name)).unwrap_or_default();
            let lines: Vec<&str> = tail.lines().rev().take(15).collect();
            text += &format!(
                "\n--- {name}\n{}",
                lines.into_iter().rev().collect::<Vec<_>>().join("\n")
            );
        }
        text
    }
}

/// Four tiny cells in `dir`: TF-DQN and TF-DDQN at n = 3, TF-DDQN at n = 5,
/// and the curriculum 3→5 from the TF-DDQN n = 3 cell.
fn manifest(dir: &Path) -> Manifest {
    let tiny = |extra: &[&str]| -> Vec<String> {
        [
            "--seed",
            "1",
            "--episodes",
            "3",
            "--eval-episodes",
            "2",
            "--learning-starts",
            "200",
        ]
        .iter()
        .chain(extra)
        .map(|s| s.to_string())
        .collect()
    };
    let cell = |id: usize, name: &str, group: &str, episodes: u64, args: Vec<String>, after| Cell {
        id,
        name: name.into(),
        group: group.into(),
        seed: 1,
        episodes,
        train_args: args,
        after,
    };
    let init = dir.join("ddqn_n3_s1/model.safetensors");
    let mut curriculum = tiny(&["--algo", "ddqn", "--obstacles", "5", "--init-from"]);
    curriculum.push(init.to_string_lossy().into_owned());
    Manifest {
        description: "four tiny cells".into(),
        cells: vec![
            cell(
                0,
                "dqn_n3_s1",
                "dqn_n3",
                3,
                tiny(&["--algo", "dqn", "--obstacles", "3"]),
                vec![],
            ),
            cell(
                1,
                "ddqn_n3_s1",
                "ddqn_n3",
                3,
                tiny(&["--algo", "ddqn", "--obstacles", "3"]),
                vec![],
            ),
            cell(
                2,
                "ddqn_n5_s1",
                "ddqn_n5",
                3,
                tiny(&["--algo", "ddqn", "--obstacles", "5"]),
                vec![],
            ),
            cell(
                3,
                "curriculum_3to5_s1",
                "curriculum_3to5",
                3,
                curriculum,
                vec![1],
            ),
        ],
    }
}

fn write_manifest(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("manifest.json");
    std::fs::write(&path, serde_json::to_string_pretty(&manifest(dir)).unwrap()).unwrap();
    path
}

#[test]
fn a_sweep_on_slurm_reports_what_sweep_run_reports() {
    let tools = ["munged", "slurmctld", "slurmd", "sbatch", "squeue", "sinfo"];
    let missing: Vec<&str> = tools.iter().copied().filter(|t| !on_path(t)).collect();
    if !missing.is_empty() || !is_root() {
        let why = format!("missing {missing:?}, root: {}", is_root());
        assert!(
            std::env::var("TF_REQUIRE_SLURM").as_deref() != Ok("1"),
            "TF_REQUIRE_SLURM=1 but Slurm cannot run here: {why}"
        );
        eprintln!("skipped: a single-node Slurm needs slurm-wlm, munge and root ({why})");
        return;
    }
    let root = std::env::temp_dir().join(format!("tfddqn-slurm-{}", std::process::id()));
    let cluster = Cluster::start(&root.join("cluster"));

    let on_slurm = write_manifest(&root.join("on-slurm"));
    let submitted = output(
        sim_host()
            .args([
                "sweep",
                "submit",
                "--submit",
                "--time",
                "00:10:00",
                "--cpus-per-task",
                "1",
            ])
            .arg("--manifest")
            .arg(&on_slurm)
            .env("SLURM_CONF", &cluster.conf),
    );
    assert_eq!(submitted.matches(": job ").count(), 2, "{submitted}");
    let deadline = Instant::now() + Duration::from_secs(600);
    loop {
        let queue = output(cluster.client("squeue").args(["-h", "-o", "%i %T"]));
        if queue.trim().is_empty() {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "still queued: {queue}{}",
            cluster.logs()
        );
        std::thread::sleep(Duration::from_secs(1));
    }
    for cell in manifest(&root.join("on-slurm")).cells {
        let done = root
            .join("on-slurm")
            .join(&cell.name)
            .join("eval/summary.json");
        let logs: Vec<String> = std::fs::read_dir(root.join("on-slurm/slurm"))
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .filter(|e| e.path().extension().is_some_and(|x| x == "log"))
                    .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
                    .collect()
            })
            .unwrap_or_default();
        assert!(
            done.exists(),
            "cell {} did not finish on Slurm: {logs:?}{}",
            cell.name,
            cluster.logs()
        );
    }

    let here = write_manifest(&root.join("here"));
    output(
        sim_host()
            .args(["sweep", "run", "--jobs", "2", "--manifest"])
            .arg(&here),
    );
    for manifest in [&on_slurm, &here] {
        output(
            sim_host()
                .args(["sweep", "report", "--manifest"])
                .arg(manifest),
        );
    }
    let report = |dir: &str| std::fs::read(root.join(dir).join("report.md")).unwrap();
    let text = String::from_utf8(report("here")).unwrap();
    assert!(text.contains("4 of 4 cells finished"), "{text}");
    for group in ["dqn_n3", "ddqn_n3", "ddqn_n5", "curriculum_3to5"] {
        assert!(
            text.contains(&format!("| {group} | 1 |")),
            "{group} in {text}"
        );
    }
    // The same results; the time columns say how long each engine took.
    let results = |dir: &str| without_times(&String::from_utf8(report(dir)).unwrap());
    assert_eq!(
        results("on-slurm"),
        results("here"),
        "sweep report after Slurm and after sweep run"
    );
    drop(cluster);
    let _ = std::fs::remove_dir_all(&root);
}

/// A report with its tables' last two columns (training CPU hours and wall
/// hours) cut off.
fn without_times(report: &str) -> String {
    report
        .lines()
        .map(|line| {
            if !line.starts_with('|') {
                return line.to_string();
            }
            let cells: Vec<&str> = line.split('|').collect();
            let keep = cells.len().saturating_sub(3);
            cells[..keep].join("|")
        })
        .collect::<Vec<_>>()
        .join("\n")
}
