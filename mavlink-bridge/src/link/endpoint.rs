//! A link that speaks MAVLink frames as one participant: our identity,
//! sequence numbers and signature on the way out; on the way in the
//! deframer, the signature check and a routing table after mavlink-router's.
//!
//! Routing: each `(system, component)` belongs to the address it first
//! spoke from on this link. A frame claiming it from another address, or
//! claiming to be us, is dropped and counted as `spoofed`; frames to send go
//! only where their system was heard. So a second peer on a `udpin` port can
//! neither inject a vehicle's telemetry nor draw our setpoints to itself.
//! (A peer that speaks *first* as the vehicle owns the route: only signing
//! stops that.) On links with one peer (`udpout`, TCP, serial) everything
//! goes to that peer and addresses cannot be told apart.
//!
//! Guarantees: at most [`MAX_ROUTES`] routes and [`MAX_INBOX`] frames queued
//! (the oldest goes first); every frame dropped is counted in [`LinkStats`].

use crate::link::clock::{system_clock, SharedClock};
use crate::link::signing::{Signer, Verdict};
use crate::link::tlog::Tlog;
use crate::link::wire::{encode, Deframer, Frame, WireStats, MAX_FRAME_LEN};
use crate::link::Link;
use crate::MavMessage;
use mavlink::dialects::common::MavType;
use mavlink::{MavHeader, Message};
use std::collections::VecDeque;
use std::io;
use std::net::SocketAddr;
use std::time::Duration;

/// Systems and components the routing table holds.
pub const MAX_ROUTES: usize = 16;
/// Frames received and not yet taken.
pub const MAX_INBOX: usize = 256;

/// Where a `(system, component)` was first heard.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Route {
    /// System id.
    pub system: u8,
    /// Component id.
    pub component: u8,
    /// Its address (`None` on a link with one peer).
    pub address: Option<SocketAddr>,
    /// Its heartbeat says it is a ground station.
    pub gcs: bool,
}

/// What the endpoint received, dropped and sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// The deframer's counts (frames, bad CRC, malformed, …).
    pub wire: WireStats,
    /// Frames claiming a route owned by another address, or our identity.
    pub spoofed: u64,
    /// Frames from a new system with the routing table full.
    pub unrouted: u64,
    /// Frames addressed to another system.
    pub not_for_us: u64,
    /// Unsigned frames refused because a key is set.
    pub unsigned: u64,
    /// Frames whose signature is not ours.
    pub bad_signature: u64,
    /// Signed frames replayed (or from too many streams).
    pub replayed: u64,
    /// Frames dropped because the inbox was full.
    pub inbox_overflow: u64,
    /// Frames sent.
    pub sent: u64,
}

impl LinkStats {
    /// Frames that arrived intact but were refused.
    pub fn refused(&self) -> u64 {
        self.spoofed + self.unrouted + self.unsigned + self.bad_signature + self.replayed
    }
}

/// The inbound side: routes, signature check, inbox, log.
#[derive(Debug)]
struct Router {
    own: (u8, u8),
    routes: Vec<Route>,
    inbox: VecDeque<Frame>,
    signer: Option<Signer>,
    tlog: Option<Tlog>,
    stats: LinkStats,
}

impl Router {
    /// Whether a frame whose checksum holds may be decoded, from its
    /// header and bytes alone: logged, its signature checked, its route
    /// looked up (and made, for a new sender). Every refusal is counted.
    fn admit(
        &mut self,
        header: &MavHeader,
        raw: &[u8],
        from: Option<SocketAddr>,
        unix_us: u64,
    ) -> bool {
        if let Some(log) = &mut self.tlog {
            log.record(unix_us, raw);
        }
        let count = |n: &mut u64| {
            *n += 1;
            false
        };
        if let Some(signer) = &mut self.signer {
            match signer.verify(raw) {
                Verdict::Accepted => {}
                Verdict::Unsigned => return count(&mut self.stats.unsigned),
                Verdict::BadSignature => return count(&mut self.stats.bad_signature),
                Verdict::Replayed | Verdict::TooManyStreams => {
                    return count(&mut self.stats.replayed)
                }
            }
        }
        let Ok(system) = u8::try_from(header.system_id) else {
            return count(&mut self.stats.unrouted);
        };
        let component = header.component_id;
        if (system, component) == self.own {
            return count(&mut self.stats.spoofed);
        }
        let known = self
            .routes
            .iter()
            .find(|r| (r.system, r.component) == (system, component));
        match known {
            Some(route) if route.address != from => count(&mut self.stats.spoofed),
            Some(_) => true,
            None if self.routes.len() >= MAX_ROUTES => count(&mut self.stats.unrouted),
            None => {
                self.routes.push(Route {
                    system,
                    component,
                    address: from,
                    gcs: false,
                });
                true
            }
        }
    }

    /// A decoded frame that [`Router::admit`] let through: a ground
    /// station's heartbeat marks its route; one addressed to another
    /// system is dropped; the rest goes to the inbox.
    fn deliver(&mut self, frame: Frame) {
        if let MavMessage::HEARTBEAT(h) = &frame.message {
            let id = (frame.header.system_id, frame.header.component_id);
            if let Some(route) = self
                .routes
                .iter_mut()
                .find(|r| (u32::from(r.system), r.component) == id)
            {
                route.gcs |= h.mavtype == MavType::MAV_TYPE_GCS;
            }
        }
        let addressed = frame.message.target_system_id();
        if addressed.is_some_and(|t| t != 0 && t != self.own.0) {
            return self.stats.not_for_us += 1;
        }
        if self.inbox.len() >= MAX_INBOX {
            self.inbox.pop_front();
            self.stats.inbox_overflow += 1;
        }
        self.inbox.push_back(frame);
    }
}

/// A MAVLink participant on a link.
#[derive(Debug)]
pub struct Endpoint {
    link: Link,
    deframer: Deframer,
    router: Router,
    clock: SharedClock,
    sequence: u8,
}

impl Endpoint {
    /// Speaks on `link` as `system_id`/`component_id`, on the machine's clock.
    pub fn new(link: Link, system_id: u8, component_id: u8) -> Self {
        Self {
            link,
            deframer: Deframer::new(),
            router: Router {
                own: (system_id, component_id),
                routes: Vec::new(),
                inbox: VecDeque::new(),
                signer: None,
                tlog: None,
                stats: LinkStats::default(),
            },
            clock: system_clock(),
            sequence: 0,
        }
    }

    /// Runs on `clock` (a fake clock in tests).
    pub fn with_clock(mut self, clock: SharedClock) -> Self {
        self.clock = clock;
        self
    }

    /// Signs everything sent and refuses what is not signed with the key.
    pub fn with_signing(mut self, signer: Signer) -> Self {
        self.router.signer = Some(signer);
        self
    }

    /// Logs every frame sent and received into `tlog`.
    pub fn with_tlog(mut self, tlog: Tlog) -> Self {
        self.router.tlog = Some(tlog);
        self
    }

    /// The clock the endpoint runs on.
    pub fn clock(&self) -> &SharedClock {
        &self.clock
    }

    /// The link underneath.
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Our system id.
    pub fn system_id(&self) -> u8 {
        self.router.own.0
    }

    /// Frames received, refused and sent so far.
    pub fn stats(&self) -> LinkStats {
        LinkStats {
            wire: self.deframer.stats(),
            ..self.router.stats
        }
    }

    /// The routing table.
    pub fn routes(&self) -> &[Route] {
        &self.router.routes
    }

    /// Flushes the telemetry log: the frames it holds, or its first error.
    pub fn finish_tlog(&mut self) -> Option<Result<u64, String>> {
        self.router.tlog.as_mut().map(Tlog::finish)
    }

    fn address_of(&self, system: u8, component: u8) -> Option<SocketAddr> {
        self.router
            .routes
            .iter()
            .find(|r| r.system == system && (component == 0 || r.component == component))
            .and_then(|r| r.address)
    }

    /// Sends `message` as us to `system`/`component` (0: any component),
    /// at the address it was heard from; `Ok(false)` when it has not been
    /// heard on a link without a fixed peer.
    pub fn send_to(&mut self, system: u8, component: u8, message: &MavMessage) -> io::Result<bool> {
        let to = self.address_of(system, component);
        if to.is_none() && !self.link.has_fixed_peer() {
            return Ok(false);
        }
        let (s, c) = self.router.own;
        self.send_frame(s, c, message, &[to])
    }

    /// Who this link heard and what it refused, in words (for an error
    /// that says nobody answered).
    pub fn heard(&self) -> String {
        let heard: Vec<String> = self
            .routes()
            .iter()
            .map(|r| match r.address {
                Some(a) => format!("{}:{} from {a}", r.system, r.component),
                None => format!("{}:{}", r.system, r.component),
            })
            .collect();
        let mut text = if heard.is_empty() {
            String::new()
        } else {
            format!(" (heard {})", heard.join(", "))
        };
        // Signing refuses frames before anyone is heard: say so, or the
        // line reads as silence.
        let stats = self.stats();
        if stats.unsigned > 0 {
            text.push_str(&format!(
                "; {} unsigned frames were refused: is signing set up on the autopilot?",
                stats.unsigned
            ));
        }
        if stats.bad_signature > 0 {
            text.push_str(&format!(
                "; {} frames signed with another key were refused: does the autopilot use the same key?",
                stats.bad_signature
            ));
        }
        text
    }

    /// Sends `message` as us to every route `wanted` picks (one frame per
    /// address), or to the link's one peer; how many went out.
    pub fn send_where(
        &mut self,
        message: &MavMessage,
        wanted: impl Fn(&Route) -> bool,
    ) -> io::Result<usize> {
        let (s, c) = self.router.own;
        if self.link.has_fixed_peer() {
            return Ok(usize::from(self.send_frame(s, c, message, &[None])?));
        }
        let addresses = self.addresses(wanted);
        let sent = self.send_frame(s, c, message, &addresses)?;
        Ok(if sent { addresses.len() } else { 0 })
    }

    /// Sends `message` as us to the link's one peer, or to every address
    /// heard (a ground station's view of a link).
    pub fn send(&mut self, message: &MavMessage) -> io::Result<bool> {
        let (s, c) = self.router.own;
        self.send_as(s, c, message)
    }

    /// Sends `message` as `system_id`/`component_id` to every address
    /// heard (the SITL vehicle also speaks for the target it simulates).
    pub fn send_as(
        &mut self,
        system_id: u8,
        component_id: u8,
        message: &MavMessage,
    ) -> io::Result<bool> {
        if self.link.has_fixed_peer() {
            return self.send_frame(system_id, component_id, message, &[None]);
        }
        let addresses = self.addresses(|_| true);
        self.send_frame(system_id, component_id, message, &addresses)
    }

    /// The distinct addresses of the routes `wanted` picks.
    fn addresses(&self, wanted: impl Fn(&Route) -> bool) -> Vec<Option<SocketAddr>> {
        let mut addresses = Vec::new();
        for r in self.router.routes.iter().filter(|r| wanted(r)) {
            if !addresses.contains(&r.address) {
                addresses.push(r.address);
            }
        }
        addresses
    }

    fn send_frame(
        &mut self,
        system_id: u8,
        component_id: u8,
        message: &MavMessage,
        to: &[Option<SocketAddr>],
    ) -> io::Result<bool> {
        let header = MavHeader {
            system_id: u32::from(system_id),
            component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let mut out = [0; MAX_FRAME_LEN];
        let unix_us = self.clock.unix_micros();
        let n = match &mut self.router.signer {
            Some(signer) => signer.encode(header, message, unix_us, &mut out),
            None => encode(header, message, &mut out),
        };
        let bytes = out.get(..n).unwrap_or_default();
        let mut sent = false;
        for &address in to {
            sent |= self.link.send(bytes, address)?;
        }
        if sent {
            self.router.stats.sent += 1;
            if let Some(log) = &mut self.router.tlog {
                log.record(unix_us, bytes);
            }
        }
        Ok(sent)
    }

    /// Sends bytes as they are to the link's one peer or the first route
    /// (fault injection in tests and the SITL).
    pub fn send_raw(&mut self, bytes: &[u8]) -> io::Result<bool> {
        let to = self.router.routes.first().and_then(|r| r.address);
        self.link.send(bytes, to)
    }

    /// The next frame to arrive within `timeout`, `None` if none did. Bad
    /// and refused frames are dropped and counted, never returned.
    pub fn recv(&mut self, timeout: Duration) -> io::Result<Option<Frame>> {
        let deadline = self.clock.now() + timeout;
        loop {
            if let Some(frame) = self.router.inbox.pop_front() {
                return Ok(Some(frame));
            }
            let left = deadline.saturating_duration_since(self.clock.now());
            let unix_us = self.clock.unix_micros();
            let received = self.link.recv(left)?;
            let from = received.from;
            let router = &mut self.router;
            let mut admit = |h: &MavHeader, raw: &[u8]| router.admit(h, raw, from, unix_us);
            let mut decoded = Vec::new();
            for &b in received.bytes {
                self.deframer.feed(b);
                while let Some(r) = self.deframer.next_admitted(&mut admit) {
                    decoded.extend(r.ok());
                }
            }
            if received.datagram {
                while let Some(r) = self.deframer.end_of_datagram(&mut admit) {
                    decoded.extend(r.ok());
                }
            }
            for frame in decoded {
                self.router.deliver(frame);
            }
            // A flood that never pauses must not hold the caller past its
            // deadline: it has setpoints to send.
            if self.clock.now() >= deadline {
                return Ok(self.router.inbox.pop_front());
            }
        }
    }
}
