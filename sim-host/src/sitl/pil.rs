//! Processor in the loop: the Cortex-M4 companion image under QEMU flies
//! the SITL vehicle over its USART.
//!
//! QEMU's `netduinoplus2` puts USART1 on the first `-serial` chardev; here
//! that is a TCP connection to a listener of ours (`-serial
//! tcp:127.0.0.1:PORT`: QEMU connects at start-up, before the core runs, so
//! no byte is lost). A tap relays the byte stream to the SITL vehicle's UDP
//! link, one datagram per MAVLink frame, and keeps the companion's decision
//! records. QEMU's USART model holds one received byte and takes the next
//! only when the core has read it, so the link never overruns; its
//! transmission is synchronous.
//!
//! The image is built for the episode: the mission goes in through
//! `TFDQ_MISSION`, the model through `TFDQ_MODEL` and its public key
//! through `TFDQ_MODEL_KEY` (see the image's `build.rs`).

use crate::report::device_report::{build_image, footprint, parse_output};
use crate::sitl::companion::CompanionRun;
use anyhow::{anyhow, bail, Context, Result};
use mavlink_bridge::behaviour::companion::FlightEnd;
use mavlink_bridge::behaviour::decision_record::{DecisionRecord, RecordAssembler};
use mavlink_bridge::behaviour::flight_log::in_flight;
use mavlink_bridge::link::signing::SigningKey;
use mavlink_bridge::link::tlog::Tlog;
use mavlink_bridge::link::wire::Deframer;
use mavlink_bridge::MavMessage;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The companion image, relative to the workspace root.
pub const IMAGE: &str = "target/thumbv7em-none-eabihf/firmware/companion";
/// How long QEMU may take to connect to the serial listener.
const CONNECT_WAIT: Duration = Duration::from_secs(20);
/// How often the tap's threads look at their stop flag.
const TAP_SLICE: Duration = Duration::from_millis(20);

/// How to run the image.
#[derive(Clone, Debug)]
pub struct PilOptions {
    /// The workspace root (where `cargo build` runs).
    pub root: PathBuf,
    /// Build the image for the mission (else run the one at [`IMAGE`]).
    pub build: bool,
    /// Write every frame both ways here.
    pub tlog: Option<PathBuf>,
    /// Build the image with this MAVLink 2 signing key (it then signs
    /// everything and accepts only frames signed with it); the SITL
    /// vehicle gets the same key.
    pub signing_key: Option<SigningKey>,
    /// Link this model file into the image (`TFDQ_MODEL`; else the shipped
    /// one).
    pub model: Option<PathBuf>,
    /// Build the image with this model public key (`TFDQ_MODEL_KEY`): it
    /// then loads only a model signed with it.
    pub model_key: Option<PathBuf>,
}

/// What the device measured and the image's footprint.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct DeviceFigures {
    /// Decisions the controller took on the device.
    pub decisions: u64,
    /// Mean instructions of one decision (`Controller::step`).
    pub instructions_per_decision: f64,
    /// The most instructions one decision took.
    pub max_instructions_per_decision: u64,
    /// Instructions of everything else the core did (frames, session,
    /// setpoints), per setpoint sent.
    pub instructions_per_setpoint_cycle: f64,
    /// The deepest the stack went (painted), bytes.
    pub stack_peak_bytes: u64,
    /// Instructions per SysTick tick (calibrated on the device).
    pub instructions_per_tick: f64,
    /// Frames the image decoded and dropped.
    pub frames: u64,
    /// Frames dropped (CRC, unparsable, malformed).
    pub frames_dropped: u64,
    /// Good frames of messages the image does not read (its subset).
    pub frames_not_read: u64,
    /// Received bytes the image had no room for.
    pub rx_dropped: u64,
    /// Flash of the image, bytes.
    pub flash_bytes: u64,
    /// Static RAM of the image (data, bss), bytes.
    pub static_ram_bytes: u64,
    /// The companion's clock at the end, ms.
    pub elapsed_ms: u64,
    /// Frames written to the telemetry log.
    #[serde(skip)]
    pub tlog_frames: Option<u64>,
    /// Everything the image printed at the end, by key.
    pub printed: BTreeMap<String, String>,
}

/// The image running under QEMU, with its tap.
pub struct Pil {
    qemu: Child,
    udp: SocketAddr,
    stop: Arc<AtomicBool>,
    tap: Vec<JoinHandle<Result<()>>>,
    tapped: Arc<Mutex<Tapped>>,
    tlog: Arc<Mutex<Option<Tlog>>>,
    elf: Vec<u8>,
}

/// What the tap saw from the device.
#[derive(Default)]
struct Tapped {
    assembler: RecordAssembler,
    records: Vec<DecisionRecord>,
    setpoints: u64,
    flight_setpoints: u64,
}

impl Pil {
    /// Builds the image for `mission` (bytes), starts QEMU and the tap.
    pub fn start(options: &PilOptions, mission: &[u8]) -> Result<Self> {
        if options.build {
            build_for_mission(options, mission)?;
        }
        let elf_path = options.root.join(IMAGE);
        let elf = std::fs::read(&elf_path)
            .with_context(|| format!("cannot read the companion image {}", elf_path.display()))?;
        let listener =
            TcpListener::bind("127.0.0.1:0").context("cannot listen for QEMU's serial port")?;
        let port = listener.local_addr()?.port();
        let qemu = Command::new("qemu-system-arm")
            .args([
                "-cpu",
                "cortex-m4",
                "-machine",
                "netduinoplus2",
                "-display",
                "none",
                "-monitor",
                "none",
                "-icount",
                "shift=0",
                "-semihosting-config",
                "enable=on,target=native",
                "-serial",
            ])
            .arg(format!("tcp:127.0.0.1:{port}"))
            .arg("-kernel")
            .arg(&elf_path)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .context("cannot run qemu-system-arm (bash .ci/setup installs it)")?;
        let mut pil = Self {
            qemu,
            udp: "127.0.0.1:0".parse()?,
            stop: Arc::new(AtomicBool::new(false)),
            tap: Vec::new(),
            tapped: Arc::new(Mutex::new(Tapped::default())),
            tlog: Arc::new(Mutex::new(None)),
            elf,
        };
        if let Some(path) = &options.tlog {
            let log =
                Tlog::create(path).with_context(|| format!("cannot create {}", path.display()))?;
            pil.tlog = Arc::new(Mutex::new(Some(log)));
        }
        let serial = accept_within(&listener, CONNECT_WAIT, &mut pil.qemu)?;
        let udp = UdpSocket::bind("127.0.0.1:0")?;
        pil.udp = udp.local_addr()?;
        pil.start_tap(serial, udp)?;
        Ok(pil)
    }

    /// Where the SITL vehicle sends its datagrams.
    pub fn udp_address(&self) -> SocketAddr {
        self.udp
    }

    fn start_tap(&mut self, serial: TcpStream, udp: UdpSocket) -> Result<()> {
        serial.set_nodelay(true)?;
        serial.set_read_timeout(Some(TAP_SLICE))?;
        udp.set_read_timeout(Some(TAP_SLICE))?;
        let vehicle = Arc::new(Mutex::new(None::<SocketAddr>));
        // Device → vehicle: one datagram per frame; the records are kept.
        let (mut from_device, to_vehicle) = (serial.try_clone()?, udp.try_clone()?);
        let (stop, tapped, peer, tlog) = (
            Arc::clone(&self.stop),
            Arc::clone(&self.tapped),
            Arc::clone(&vehicle),
            Arc::clone(&self.tlog),
        );
        self.tap.push(
            thread::Builder::new()
                .name("pil-uplink".into())
                .spawn(move || {
                    let mut deframer = Deframer::new();
                    let mut buf = [0u8; 4096];
                    while !stop.load(Ordering::Relaxed) {
                        let n = match from_device.read(&mut buf) {
                            Ok(0) => return Ok(()),
                            Ok(n) => n,
                            Err(e) if closed(&e) => return Ok(()),
                            Err(e)
                                if matches!(
                                    e.kind(),
                                    ErrorKind::WouldBlock | ErrorKind::TimedOut
                                ) =>
                            {
                                continue
                            }
                            Err(e) => return Err(e.into()),
                        };
                        for &b in buf.iter().take(n) {
                            let mut result = deframer.push(b);
                            while let Some(r) = result {
                                if let Ok(frame) = r {
                                    let mut t =
                                        tapped.lock().map_err(|_| anyhow!("tap lock poisoned"))?;
                                    if matches!(
                                        frame.message,
                                        MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)
                                    ) {
                                        t.setpoints += 1;
                                        t.flight_setpoints += u64::from(in_flight(&t.records));
                                    }
                                    if let Some(record) = t.assembler.push(&frame.message) {
                                        t.records.push(record);
                                    }
                                    drop(t);
                                    let to =
                                        *peer.lock().map_err(|_| anyhow!("tap lock poisoned"))?;
                                    record(&tlog, deframer.last_frame())?;
                                    if let Some(to) = to {
                                        to_vehicle.send_to(deframer.last_frame(), to)?;
                                    }
                                }
                                result = deframer.next();
                            }
                        }
                    }
                    Ok(())
                })?,
        );
        // Vehicle → device: the bytes as they come.
        let (mut to_device, from_vehicle) = (serial, udp);
        let (stop, tlog) = (Arc::clone(&self.stop), Arc::clone(&self.tlog));
        self.tap.push(
            thread::Builder::new()
                .name("pil-downlink".into())
                .spawn(move || {
                    let mut buf = [0u8; 4096];
                    while !stop.load(Ordering::Relaxed) {
                        match from_vehicle.recv_from(&mut buf) {
                            Ok((n, from)) => {
                                *vehicle.lock().map_err(|_| anyhow!("tap lock poisoned"))? =
                                    Some(from);
                                let bytes = buf.get(..n).unwrap_or_default();
                                record(&tlog, bytes)?;
                                match to_device.write_all(bytes) {
                                    Ok(()) => {}
                                    // QEMU exited: the flight is over.
                                    Err(e) if closed(&e) => return Ok(()),
                                    Err(e) => return Err(e.into()),
                                }
                            }
                            Err(e)
                                if matches!(
                                    e.kind(),
                                    ErrorKind::WouldBlock | ErrorKind::TimedOut
                                ) => {}
                            Err(e) => return Err(e.into()),
                        }
                    }
                    Ok(())
                })?,
        );
        Ok(())
    }

    /// Waits (at most `limit`) for the image to finish its flight and exit;
    /// returns the flight and what the device measured.
    /// `progress` hears the number of boundaries reported, once a second.
    pub fn wait(
        mut self,
        limit: Duration,
        progress: &mut dyn FnMut(usize),
    ) -> Result<(CompanionRun, DeviceFigures)> {
        let mut next_note = Instant::now();
        let deadline = Instant::now() + limit;
        let status = loop {
            if let Some(status) = self.qemu.try_wait()? {
                break Some(status);
            }
            if Instant::now() >= deadline {
                let _ = self.qemu.kill();
                let _ = self.qemu.wait();
                break None;
            }
            if Instant::now() >= next_note {
                next_note += Duration::from_secs(1);
                let reported = self.tapped.lock().map_or(0, |t| t.records.len());
                progress(reported);
            }
            thread::sleep(Duration::from_millis(50));
        };
        self.stop.store(true, Ordering::Relaxed);
        for t in self.tap.drain(..) {
            t.join().map_err(|_| anyhow!("a tap thread panicked"))??;
        }
        let mut stdout = String::new();
        if let Some(mut o) = self.qemu.stdout.take() {
            o.read_to_string(&mut stdout)?;
        }
        let mut stderr = String::new();
        if let Some(mut e) = self.qemu.stderr.take() {
            e.read_to_string(&mut stderr)?;
        }
        if status.is_none() {
            bail!("the companion image did not finish within {limit:?}:\n{stdout}{stderr}");
        }
        let kv = parse_output(&stdout);
        let end = kv
            .get("end")
            .cloned()
            .ok_or_else(|| anyhow!("the image printed no end:\n{stdout}{stderr}"))?;
        let mut figures = figures(&kv, &self.elf)?;
        let finished = self
            .tlog
            .lock()
            .map_err(|_| anyhow!("tap lock poisoned"))?
            .as_mut()
            .map(Tlog::finish)
            .transpose()
            .map_err(|e| anyhow!("telemetry log: {e}"))?;
        figures.tlog_frames = finished;
        let tapped = std::mem::take(
            &mut *self
                .tapped
                .lock()
                .map_err(|_| anyhow!("tap lock poisoned"))?,
        );
        let completed = end.starts_with("Completed");
        Ok((
            CompanionRun {
                records: tapped.records,
                end: if completed {
                    FlightEnd::Completed {
                        handed_over: end == "Completed(handed_over)",
                    }
                } else {
                    return Err(anyhow!("the companion image ended: {end}\n{stdout}"));
                },
                setpoints: u32::try_from(tapped.setpoints).unwrap_or(u32::MAX),
                flight_setpoints: u32::try_from(tapped.flight_setpoints).unwrap_or(u32::MAX),
            },
            figures,
        ))
    }
}

impl Drop for Pil {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.qemu.kill();
        let _ = self.qemu.wait();
    }
}

/// Writes `frame` to the telemetry log, if there is one.
fn record(tlog: &Mutex<Option<Tlog>>, frame: &[u8]) -> Result<()> {
    let mut log = tlog.lock().map_err(|_| anyhow!("tap lock poisoned"))?;
    if let Some(log) = log.as_mut() {
        let unix_us = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        log.record(unix_us, frame);
    }
    Ok(())
}

/// Whether an error says QEMU closed the serial connection (it exits at
/// the end of the flight).
fn closed(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        ErrorKind::BrokenPipe | ErrorKind::ConnectionReset | ErrorKind::ConnectionAborted
    )
}

/// Builds the companion image with `mission` (and `key`, when signing)
/// linked in.
fn build_for_mission(options: &PilOptions, mission: &[u8]) -> Result<()> {
    let root = &options.root;
    let dir = root.join("target/pil");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let path = dir.join("mission.bin");
    std::fs::write(&path, mission).with_context(|| format!("cannot write {}", path.display()))?;
    let mut env: Vec<(&str, &Path)> = vec![("TFDQ_MISSION", &path)];
    if let Some(model) = &options.model {
        env.push(("TFDQ_MODEL", model));
    }
    if let Some(key) = &options.model_key {
        env.push(("TFDQ_MODEL_KEY", key));
    }
    let Some(key) = &options.signing_key else {
        return build_image(root, "companion", &env);
    };
    // The key reaches the build as a file, removed once the image holds it.
    let key_path = dir.join("signing.key");
    std::fs::write(&key_path, key.as_bytes())
        .with_context(|| format!("cannot write {}", key_path.display()))?;
    env.push(("TFDQ_SIGNING_KEY", &key_path));
    let built = build_image(root, "companion", &env);
    std::fs::remove_file(&key_path)
        .with_context(|| format!("cannot remove {}", key_path.display()))?;
    built
}

/// Accepts QEMU's serial connection, unless QEMU exits first or `wait` passes.
fn accept_within(listener: &TcpListener, wait: Duration, qemu: &mut Child) -> Result<TcpStream> {
    listener.set_nonblocking(true)?;
    let deadline = Instant::now() + wait;
    loop {
        match listener.accept() {
            Ok((stream, _)) => {
                stream.set_nonblocking(false)?;
                return Ok(stream);
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {}
            Err(e) => return Err(e.into()),
        }
        if let Some(status) = qemu.try_wait()? {
            bail!("QEMU exited ({status}) before connecting its serial port");
        }
        if Instant::now() >= deadline {
            bail!("QEMU did not connect its serial port within {wait:?}");
        }
        thread::sleep(Duration::from_millis(10));
    }
}

/// The device's figures from its output and its ELF.
fn figures(kv: &BTreeMap<String, String>, elf: &[u8]) -> Result<DeviceFigures> {
    let num = |k: &str| -> Result<u64> {
        kv.get(k)
            .ok_or_else(|| anyhow!("the image did not print {k}"))?
            .parse()
            .with_context(|| format!("{k} is not a number"))
    };
    let (flash_bytes, static_ram_bytes) = footprint(elf)?;
    let decisions = num("decisions")?;
    let setpoints = num("setpoints")?;
    let decision = num("decision_instructions")?;
    let busy = num("busy_instructions")?;
    Ok(DeviceFigures {
        decisions,
        instructions_per_decision: decision as f64 / decisions.max(1) as f64,
        max_instructions_per_decision: num("max_decision_instructions")?,
        instructions_per_setpoint_cycle: busy.saturating_sub(decision) as f64
            / setpoints.max(1) as f64,
        instructions_per_tick: num("milli_instructions_per_tick")? as f64 / 1000.0,
        frames: num("frames")?,
        frames_dropped: num("frames_dropped")?,
        frames_not_read: num("frames_not_read")?,
        rx_dropped: num("rx_dropped")?,
        flash_bytes,
        static_ram_bytes,
        stack_peak_bytes: num("stack_peak_bytes")?,
        elapsed_ms: num("elapsed_ms")?,
        tlog_frames: None,
        printed: kv.clone(),
    })
}
