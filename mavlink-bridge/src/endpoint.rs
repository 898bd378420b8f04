//! A link that speaks MAVLink frames: our identity and sequence numbers on
//! the way out, the deframer (and its drop counts) on the way in.

use crate::link::Link;
use crate::wire::{encode, Deframer, Frame, WireStats, MAX_FRAME_LEN};
use crate::MavMessage;
use mavlink::MavHeader;
use std::collections::VecDeque;
use std::io;
use std::time::{Duration, Instant};

/// A MAVLink participant on a link.
#[derive(Debug)]
pub struct Endpoint {
    link: Link,
    deframer: Deframer,
    system_id: u8,
    component_id: u8,
    sequence: u8,
    inbox: VecDeque<Frame>,
}

impl Endpoint {
    /// Speaks on `link` as `system_id`/`component_id`.
    pub fn new(link: Link, system_id: u8, component_id: u8) -> Self {
        Self {
            link,
            deframer: Deframer::new(),
            system_id,
            component_id,
            sequence: 0,
            inbox: VecDeque::new(),
        }
    }

    /// The link underneath.
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Our system id.
    pub fn system_id(&self) -> u8 {
        self.system_id
    }

    /// Frames decoded and dropped so far.
    pub fn stats(&self) -> WireStats {
        self.deframer.stats()
    }

    /// Sends `message` as us; `Ok(false)` when a listening link has no peer yet.
    pub fn send(&mut self, message: &MavMessage) -> io::Result<bool> {
        self.send_as(self.system_id, self.component_id, message)
    }

    /// Sends `message` as another system (the SITL vehicle also speaks for
    /// the target it simulates).
    pub fn send_as(
        &mut self,
        system_id: u8,
        component_id: u8,
        message: &MavMessage,
    ) -> io::Result<bool> {
        let header = MavHeader {
            system_id: u32::from(system_id),
            component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let mut out = [0; MAX_FRAME_LEN];
        let n = encode(header, message, &mut out);
        self.link.send(out.get(..n).unwrap_or_default())
    }

    /// Sends bytes as they are (fault injection in tests and the SITL).
    pub fn send_raw(&mut self, bytes: &[u8]) -> io::Result<bool> {
        self.link.send(bytes)
    }

    /// The next frame to arrive within `timeout`, `None` if none did. Bad
    /// frames are dropped and counted, never returned.
    pub fn recv(&mut self, timeout: Duration) -> io::Result<Option<Frame>> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(frame) = self.inbox.pop_front() {
                return Ok(Some(frame));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let received = self.link.recv(left)?;
            let datagram = received.datagram;
            let empty = received.bytes.is_empty();
            let mut valid = false;
            for &b in received.bytes {
                if let Some(Ok(frame)) = self.deframer.push(b) {
                    self.inbox.push_back(frame);
                    valid = true;
                }
            }
            if datagram {
                self.deframer.end_of_datagram();
            }
            if valid {
                self.link.adopt_last_sender();
            }
            if empty && Instant::now() >= deadline {
                return Ok(self.inbox.pop_front());
            }
        }
    }
}
