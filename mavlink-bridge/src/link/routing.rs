//! Who may speak for whom on one link, after mavlink-router's rules, and
//! the signature check: both decided on a frame's header and bytes, before
//! its payload is decoded. `no_std`, fixed memory: the host endpoint and a
//! companion MCU run this same table.
//!
//! - Each `(system, component)` belongs to the address `A` it first spoke
//!   from. The same identity from another address, or our own identity, is
//!   refused and counted as `spoofed`. (A peer that speaks *first* as the
//!   vehicle owns the route: only signing stops that.) On a point-to-point
//!   wire `A` is `()`: every frame comes from the one peer.
//! - With a key, a frame must verify ([`Signer::verify`]) before anything
//!   else is looked at.
//! - A decoded frame addressed to another system is dropped (`not_for_us`);
//!   a heartbeat of `MAV_TYPE_GCS` marks its route as a ground station's.
//!
//! Guarantees: at most [`MAX_ROUTES`] routes; every refusal is counted in
//! [`RouteStats`].

use crate::link::signing::{Signer, Verdict};
use crate::link::wire::Frame;
use crate::MavMessage;
use mavlink::dialects::common::MavType;
use mavlink::{MavHeader, Message};

/// Systems and components the table holds.
pub const MAX_ROUTES: usize = 16;

/// Where a `(system, component)` was first heard.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Route<A> {
    /// System id.
    pub system: u8,
    /// Component id.
    pub component: u8,
    /// Its address.
    pub address: A,
    /// Its heartbeat says it is a ground station.
    pub gcs: bool,
}

/// What the table refused.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RouteStats {
    /// Frames claiming a route owned by another address, or our identity.
    pub spoofed: u64,
    /// Frames from a new system with the table full.
    pub unrouted: u64,
    /// Frames addressed to another system.
    pub not_for_us: u64,
    /// Unsigned frames refused because a key is set.
    pub unsigned: u64,
    /// Frames whose signature is not ours (or that were cut short).
    pub bad_signature: u64,
    /// Signed frames replayed (or from too many streams).
    pub replayed: u64,
}

impl RouteStats {
    /// Frames that arrived intact but were refused (not counting those
    /// addressed to another system, which are not an attack).
    pub fn refused(&self) -> u64 {
        self.spoofed + self.unrouted + self.unsigned + self.bad_signature + self.replayed
    }
}

/// The routing table of one link, with its signer.
#[derive(Clone, Debug)]
pub struct Router<A> {
    own: (u8, u8),
    routes: heapless::Vec<Route<A>, MAX_ROUTES>,
    signer: Option<Signer>,
    stats: RouteStats,
}

impl<A: Copy + PartialEq> Router<A> {
    /// A table for us, `own = (system, component)`, with no key.
    pub const fn new(own: (u8, u8)) -> Self {
        Self {
            own,
            routes: heapless::Vec::new(),
            signer: None,
            stats: RouteStats {
                spoofed: 0,
                unrouted: 0,
                not_for_us: 0,
                unsigned: 0,
                bad_signature: 0,
                replayed: 0,
            },
        }
    }

    /// Refuses what is not signed with `signer`'s key (and signs with it).
    pub fn set_signer(&mut self, signer: Signer) {
        self.signer = Some(signer);
    }

    /// The signer, to sign what we send.
    pub fn signer_mut(&mut self) -> Option<&mut Signer> {
        self.signer.as_mut()
    }

    /// The signer.
    pub fn signer(&self) -> Option<&Signer> {
        self.signer.as_ref()
    }

    /// Our identity.
    pub fn own(&self) -> (u8, u8) {
        self.own
    }

    /// The routes, in the order first heard.
    pub fn routes(&self) -> &[Route<A>] {
        &self.routes
    }

    /// What was refused.
    pub fn stats(&self) -> RouteStats {
        self.stats
    }

    /// Whether a frame whose checksum holds may be decoded, from its header
    /// and bytes (as on the wire) alone: its signature checked, its route
    /// looked up (and made, for a new sender).
    pub fn admit(&mut self, header: &MavHeader, raw: &[u8], from: A) -> bool {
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
            None => {
                let route = Route {
                    system,
                    component,
                    address: from,
                    gcs: false,
                };
                self.routes.push(route).is_ok() || count(&mut self.stats.unrouted)
            }
        }
    }

    /// Whether a decoded frame that [`Router::admit`] let through is for
    /// us; a ground station's heartbeat marks its route.
    pub fn deliver(&mut self, frame: &Frame) -> bool {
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
            self.stats.not_for_us += 1;
            return false;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::signing::SigningKey;
    use mavlink::dialects::common::HEARTBEAT_DATA;

    fn header(system: u32, component: u8) -> MavHeader {
        MavHeader {
            system_id: system,
            component_id: component,
            sequence: 0,
        }
    }

    #[test]
    fn the_first_address_owns_an_identity_and_ours_is_never_anyones() {
        let mut r = Router::<u16>::new((1, 191));
        assert!(r.admit(&header(1, 1), &[], 14550));
        assert!(r.admit(&header(1, 1), &[], 14550));
        assert!(!r.admit(&header(1, 1), &[], 40000));
        assert!(!r.admit(&header(1, 191), &[], 14550));
        assert_eq!(r.stats().spoofed, 2);
        assert_eq!(r.routes().len(), 1);
    }

    #[test]
    fn the_table_is_bounded_and_a_full_one_refuses_newcomers() {
        let mut r = Router::<()>::new((1, 191));
        for system in 0..MAX_ROUTES as u32 {
            assert!(r.admit(&header(system + 2, 1), &[], ()));
        }
        assert!(!r.admit(&header(200, 1), &[], ()));
        assert_eq!(r.stats().unrouted, 1);
    }

    #[test]
    fn with_a_key_an_unsigned_frame_is_refused_before_its_route_is_made() {
        let mut r = Router::<()>::new((1, 191));
        r.set_signer(Signer::new(SigningKey::new([1; 32]), 0));
        let mut out = [0; crate::link::wire::MAX_FRAME_LEN];
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            ..HEARTBEAT_DATA::default()
        });
        let n = crate::link::wire::encode(header(255, 190), &hb, &mut out);
        assert!(!r.admit(&header(255, 190), &out[..n], ()));
        assert_eq!(r.stats().unsigned, 1);
        assert!(r.routes().is_empty());
        let mut tx = Signer::new(SigningKey::new([1; 32]), 0);
        let n = tx.encode(header(255, 190), &hb, 1, &mut out);
        assert!(r.admit(&header(255, 190), &out[..n], ()));
        let frame = Frame {
            header: header(255, 190),
            message: hb,
        };
        assert!(r.deliver(&frame));
        assert!(r.routes()[0].gcs);
    }
}
