//! A link that speaks MAVLink frames as one participant: our identity,
//! sequence numbers and signature on the way out; on the way in the
//! deframer and the routing table ([`crate::link::routing`], the signature
//! check with it), both before a frame's payload is decoded.
//!
//! Frames to send go only where their system was heard, so a second peer on
//! a `udpin` port can neither inject a vehicle's telemetry nor draw our
//! setpoints to itself. On links with one peer (`udpout`, TCP, serial)
//! everything goes to that peer and addresses cannot be told apart.
//!
//! Guarantees: at most [`MAX_ROUTES`] routes and [`MAX_INBOX`] frames queued
//! (the oldest goes first); every frame dropped is counted in [`LinkStats`].

use crate::link::clock::{system_clock, SharedClock};
pub use crate::link::routing::MAX_ROUTES;
use crate::link::routing::{self, RouteStats, Router};
use crate::link::signing::{signing_timestamp, Signer};
use crate::link::tlog::Tlog;
use crate::link::wire::{encode, Deframer, Frame, WireStats, MAX_FRAME_LEN};
use crate::link::Link;
use crate::MavMessage;
use mavlink::MavHeader;
use std::collections::VecDeque;
use std::io;
use std::net::SocketAddr;
use std::time::Duration;

/// Frames received and not yet taken.
pub const MAX_INBOX: usize = 256;

/// Where a `(system, component)` was first heard (its address is `None` on
/// a link with one peer).
pub type Route = routing::Route<Option<SocketAddr>>;

/// What the endpoint received, dropped and sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// The deframer's counts (frames, bad CRC, malformed, …).
    pub wire: WireStats,
    /// What the routing table and the signer refused.
    pub routing: RouteStats,
    /// Frames dropped because the inbox was full.
    pub inbox_overflow: u64,
    /// Frames sent.
    pub sent: u64,
}

/// A MAVLink participant on a link.
#[derive(Debug)]
pub struct Endpoint {
    link: Link,
    deframer: Deframer,
    router: Router<Option<SocketAddr>>,
    inbox: VecDeque<Frame>,
    tlog: Option<Tlog>,
    inbox_overflow: u64,
    sent: u64,
    clock: SharedClock,
    sequence: u8,
}

impl Endpoint {
    /// Speaks on `link` as `system_id`/`component_id`, on the machine's clock.
    pub fn new(link: Link, system_id: u8, component_id: u8) -> Self {
        Self {
            link,
            deframer: Deframer::new(),
            router: Router::new((system_id, component_id)),
            inbox: VecDeque::new(),
            tlog: None,
            inbox_overflow: 0,
            sent: 0,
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
        self.router.set_signer(signer);
        self
    }

    /// Logs every frame sent and received into `tlog`.
    pub fn with_tlog(mut self, tlog: Tlog) -> Self {
        self.tlog = Some(tlog);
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
        self.router.own().0
    }

    /// Frames received, refused and sent so far.
    pub fn stats(&self) -> LinkStats {
        LinkStats {
            wire: self.deframer.stats(),
            routing: self.router.stats(),
            inbox_overflow: self.inbox_overflow,
            sent: self.sent,
        }
    }

    /// The routing table.
    pub fn routes(&self) -> &[Route] {
        self.router.routes()
    }

    /// Flushes the telemetry log: the frames it holds, or its first error.
    pub fn finish_tlog(&mut self) -> Option<Result<u64, String>> {
        self.tlog.as_mut().map(Tlog::finish)
    }

    fn address_of(&self, system: u8, component: u8) -> Option<SocketAddr> {
        self.router
            .routes()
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
        let (s, c) = self.router.own();
        self.send_frame(s, c, message, &[to])
    }

    /// The link's counters in words, for the line that says a flight
    /// failed: what came in, what the deframer dropped, what was refused.
    pub fn counters(&self) -> String {
        let s = self.stats();
        format!(
            " [link: {} frames decoded, {} dropped, {} refused, {} sent]",
            s.wire.frames,
            s.wire.dropped() + s.inbox_overflow,
            s.routing.refused(),
            s.sent
        )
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
        let stats = self.router.stats();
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
        let (s, c) = self.router.own();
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
        let (s, c) = self.router.own();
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
        for r in self.router.routes().iter().filter(|r| wanted(r)) {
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
        if to.is_empty() {
            // Nowhere to send: no sequence number spent (a gap would read
            // as a lost frame at the peer).
            return Ok(false);
        }
        let header = MavHeader {
            system_id: u32::from(system_id),
            component_id,
            sequence: self.sequence,
        };
        let mut out = [0; MAX_FRAME_LEN];
        let unix_us = self.clock.unix_micros();
        let n = match self.router.signer_mut() {
            Some(signer) => signer.encode(header, message, signing_timestamp(unix_us), &mut out),
            None => encode(header, message, &mut out),
        };
        let bytes = out.get(..n).unwrap_or_default();
        let mut sent = false;
        for &address in to {
            sent |= self.link.send(bytes, address)?;
        }
        if sent {
            self.sent += 1;
            self.sequence = self.sequence.wrapping_add(1);
            if let Some(log) = &mut self.tlog {
                log.record(unix_us, bytes);
            }
        }
        Ok(sent)
    }

    /// Sends bytes as they are to the link's one peer or the first route
    /// (fault injection in tests and the SITL).
    pub fn send_raw(&mut self, bytes: &[u8]) -> io::Result<bool> {
        let to = self.router.routes().first().and_then(|r| r.address);
        self.link.send(bytes, to)
    }

    /// The next frame to arrive within `timeout`, `None` if none did. Bad
    /// and refused frames are dropped and counted, never returned.
    pub fn recv(&mut self, timeout: Duration) -> io::Result<Option<Frame>> {
        let deadline = self.clock.now() + timeout;
        loop {
            if let Some(frame) = self.inbox.pop_front() {
                return Ok(Some(frame));
            }
            let left = deadline.saturating_duration_since(self.clock.now());
            let unix_us = self.clock.unix_micros();
            let received = self.link.recv(left)?;
            let from = received.from;
            let (router, tlog) = (&mut self.router, &mut self.tlog);
            let mut admit = |h: &MavHeader, raw: &[u8]| {
                if let Some(log) = tlog.as_mut() {
                    log.record(unix_us, raw);
                }
                router.admit(h, raw, from)
            };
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
                if !self.router.deliver(&frame) {
                    continue;
                }
                if self.inbox.len() >= MAX_INBOX {
                    self.inbox.pop_front();
                    self.inbox_overflow += 1;
                }
                self.inbox.push_back(frame);
            }
            // A flood that never pauses must not hold the caller past its
            // deadline: it has setpoints to send.
            if self.clock.now() >= deadline {
                return Ok(self.inbox.pop_front());
            }
        }
    }
}
