//! A UDP impairment relay between the SITL vehicle and the bridge: the
//! radio link a real aircraft has, made repeatable. Each datagram may be
//! lost, duplicated or delayed (and so reordered); garbage datagrams may be
//! injected; the link may be cut one way or both for a while.
//!
//! Times are the vehicle's (`speedup` × wall), so a 1.8 s cut means 1.8 s of
//! the vehicle's clock at any SITL speed. Every random choice comes from one
//! ChaCha8 stream seeded by `seed`.
//!
//! Topology: the SITL vehicle sends to the relay's socket; the relay sends
//! from the same socket to the bridge; the bridge answers the relay, which
//! passes it on to the vehicle's address (learned from its first datagram).

use rand::Rng;
use std::collections::BinaryHeap;
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Largest datagram relayed.
const MAX_DATAGRAM: usize = 2048;

/// Which way a cut applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// Vehicle → bridge.
    ToBridge,
    /// Bridge → vehicle.
    ToVehicle,
    /// Both ways.
    Both,
}

impl Direction {
    fn covers(self, to_bridge: bool) -> bool {
        match self {
            Self::ToBridge => to_bridge,
            Self::ToVehicle => !to_bridge,
            Self::Both => true,
        }
    }
}

/// A cut: nothing passes in `direction` from `at_ms` for `for_ms` (vehicle
/// ms after the relay starts).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Cut {
    /// Start, vehicle ms after the relay starts.
    pub at_ms: u64,
    /// Length, vehicle ms.
    pub for_ms: u64,
    /// Which way.
    pub direction: Direction,
}

/// What the relay does to the link.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Impairment {
    /// Probability a datagram is lost, each way.
    pub loss: f64,
    /// Probability a datagram arrives twice.
    pub duplicate: f64,
    /// Each datagram is delayed uniformly in `0..=jitter_ms` (vehicle ms).
    pub jitter_ms: u64,
    /// Probability a datagram of random bytes follows a datagram.
    pub garbage: f64,
    /// Cuts.
    pub cuts: Vec<Cut>,
}

/// What passed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RelayStats {
    /// Datagrams in, each way (to the bridge, to the vehicle).
    pub received: [u64; 2],
    /// Datagrams delivered, each way (duplicates and garbage included).
    pub delivered: [u64; 2],
    /// Lost at random.
    pub lost: [u64; 2],
    /// Dropped by a cut.
    pub cut: [u64; 2],
}

/// One datagram waiting to go.
#[derive(PartialEq, Eq)]
struct Pending {
    due: Instant,
    order: u64,
    to_bridge: bool,
    bytes: Vec<u8>,
}

impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        // Earliest first in a max-heap.
        (other.due, other.order).cmp(&(self.due, self.order))
    }
}

impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

/// A running relay.
pub struct Relay {
    address: SocketAddr,
    stop: Arc<AtomicBool>,
    handle: JoinHandle<io::Result<RelayStats>>,
}

impl Relay {
    /// Starts relaying between the bridge at `bridge` and whoever else
    /// sends to the relay's address.
    pub fn start(
        bridge: SocketAddr,
        impairment: Impairment,
        speedup: f64,
        seed: u64,
    ) -> io::Result<Self> {
        let socket = UdpSocket::bind("127.0.0.1:0")?;
        socket.set_read_timeout(Some(Duration::from_millis(1)))?;
        let address = socket.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("udp-relay".into())
            .spawn(move || run(socket, bridge, impairment, speedup, seed, &flag))?;
        Ok(Self {
            address,
            stop,
            handle,
        })
    }

    /// Where the vehicle sends.
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// Stops and says what passed.
    pub fn stop(self) -> io::Result<RelayStats> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle
            .join()
            .map_err(|_| io::Error::other("the relay's thread panicked"))?
    }
}

fn run(
    socket: UdpSocket,
    bridge: SocketAddr,
    impairment: Impairment,
    speedup: f64,
    seed: u64,
    stop: &AtomicBool,
) -> io::Result<RelayStats> {
    let mut rng = crate::seeds::stream(seed, crate::seeds::Purpose::Relay);
    let start = Instant::now();
    let vehicle_ms =
        |at: Instant| (at.duration_since(start).as_secs_f64() * 1000.0 * speedup) as u64;
    let wall = |ms: u64| Duration::from_secs_f64(ms as f64 / 1000.0 / speedup);
    let mut vehicle: Option<SocketAddr> = None;
    let mut queue = BinaryHeap::new();
    let mut order = 0u64;
    let mut stats = RelayStats::default();
    let mut buf = [0u8; MAX_DATAGRAM];
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        while queue.peek().is_some_and(|p: &Pending| p.due <= now) {
            let Some(p) = queue.pop() else { break };
            let to = if p.to_bridge { Some(bridge) } else { vehicle };
            if let Some(to) = to {
                // A peer that went away is the far side's problem.
                if socket.send_to(&p.bytes, to).is_ok() {
                    stats.delivered[usize::from(!p.to_bridge)] += 1;
                }
            }
        }
        let (n, from) = match socket.recv_from(&mut buf) {
            Ok(r) => r,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                continue
            }
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => continue,
            Err(e) => return Err(e),
        };
        let to_bridge = from != bridge;
        if to_bridge {
            vehicle.get_or_insert(from);
        }
        let way = usize::from(!to_bridge);
        stats.received[way] += 1;
        let t = vehicle_ms(Instant::now());
        let cut = impairment
            .cuts
            .iter()
            .any(|c| c.direction.covers(to_bridge) && (c.at_ms..c.at_ms + c.for_ms).contains(&t));
        if cut {
            stats.cut[way] += 1;
            continue;
        }
        if rng.random_bool(impairment.loss.clamp(0.0, 1.0)) {
            stats.lost[way] += 1;
            continue;
        }
        let copies = 1 + usize::from(rng.random_bool(impairment.duplicate.clamp(0.0, 1.0)));
        let bytes = buf.get(..n).unwrap_or_default();
        for _ in 0..copies {
            let delay = wall(rng.random_range(0..=impairment.jitter_ms));
            order += 1;
            queue.push(Pending {
                due: Instant::now() + delay,
                order,
                to_bridge,
                bytes: bytes.to_vec(),
            });
        }
        if rng.random_bool(impairment.garbage.clamp(0.0, 1.0)) {
            let len = rng.random_range(1..=64);
            let mut junk: Vec<u8> = (0..len).map(|_| rng.random()).collect();
            if let Some(first) = junk.first_mut() {
                // Half of them look like the start of a MAVLink 2 frame.
                if rng.random_bool(0.5) {
                    *first = 0xFD;
                }
            }
            order += 1;
            queue.push(Pending {
                due: Instant::now(),
                order,
                to_bridge,
                bytes: junk,
            });
        }
    }
    Ok(stats)
}
