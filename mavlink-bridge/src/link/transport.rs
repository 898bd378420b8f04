//! Transports: UDP (in and out), TCP client and serial, behind one type that
//! sends byte frames and receives with a timeout, so nothing blocks forever.

use crate::link::address::{AddressError, LinkAddress};
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::time::Duration;

/// Largest datagram or read chunk taken at once.
const READ_CHUNK: usize = 2048;

/// Why a link could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The connection string is wrong.
    #[error("bad connection string {text:?}: {source}")]
    Address {
        /// What was given.
        text: String,
        /// Why it was refused.
        source: AddressError,
    },
    /// The host name did not resolve.
    #[error("cannot resolve {0}")]
    Resolve(String),
    /// The OS refused (bind, connect, open).
    #[error("cannot open {text}: {source}")]
    Open {
        /// What was given.
        text: String,
        /// The OS error.
        source: io::Error,
    },
}

enum Transport {
    Udp {
        socket: UdpSocket,
        /// `udpout`'s peer; a `udpin` link sends where it is told (the
        /// endpoint's routing table says where each system spoke from).
        fixed_peer: Option<SocketAddr>,
    },
    Tcp(TcpStream),
    Serial(Box<dyn serialport::SerialPort>),
    /// In memory, with `udpin`'s addressing (tests on a fake clock).
    Memory(Box<dyn MemoryPeer>),
}

/// The other end of an in-memory link: a simulated autopilot or attacker
/// that runs on a [`FakeClock`](crate::link::clock::FakeClock) and moves it.
pub trait MemoryPeer: Send {
    /// Takes a frame the link sent to `to`.
    fn take(&mut self, bytes: &[u8], to: SocketAddr);
    /// The next datagram arriving within `timeout` and its sender; `None`
    /// when nothing does, after moving the peer's clock on by `timeout`.
    fn give(&mut self, timeout: Duration) -> Option<(Vec<u8>, SocketAddr)>;
}

/// An open MAVLink link.
pub struct Link {
    transport: Transport,
    name: String,
    buf: Vec<u8>,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link").field("name", &self.name).finish()
    }
}

fn resolve(host: &str, port: u16) -> Result<SocketAddr, LinkError> {
    (host, port)
        .to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| LinkError::Resolve(format!("{host}:{port}")))
}

impl Link {
    /// Opens a connection string (`udpin:`, `udpout:`, `tcpout:`, `serial:`).
    pub fn open(text: &str) -> Result<Self, LinkError> {
        let address = LinkAddress::parse(text).map_err(|source| LinkError::Address {
            text: text.into(),
            source,
        })?;
        let open_err = |source| LinkError::Open {
            text: text.into(),
            source,
        };
        let transport = match address {
            LinkAddress::UdpIn { host, port } => Transport::Udp {
                socket: UdpSocket::bind(resolve(host, port)?).map_err(open_err)?,
                fixed_peer: None,
            },
            LinkAddress::UdpOut { host, port } => {
                let peer = resolve(host, port)?;
                let local: SocketAddr = if peer.is_ipv4() {
                    ([0, 0, 0, 0], 0).into()
                } else {
                    (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
                };
                Transport::Udp {
                    socket: UdpSocket::bind(local).map_err(open_err)?,
                    fixed_peer: Some(peer),
                }
            }
            LinkAddress::TcpOut { host, port } => {
                let stream =
                    TcpStream::connect_timeout(&resolve(host, port)?, Duration::from_secs(5))
                        .map_err(open_err)?;
                stream.set_nodelay(true).map_err(open_err)?;
                Transport::Tcp(stream)
            }
            LinkAddress::Serial { path, baud } => Transport::Serial(
                serialport::new(path, baud)
                    .timeout(Duration::from_millis(10))
                    .open()
                    .map_err(|e| open_err(io::Error::other(e)))?,
            ),
        };
        Ok(Self {
            transport,
            name: text.into(),
            buf: vec![0; READ_CHUNK],
        })
    }

    /// The connection string it was opened with.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The local UDP address (for `udpin:…:0`, the port the OS chose).
    pub fn local_udp_address(&self) -> Option<SocketAddr> {
        match &self.transport {
            Transport::Udp { socket, .. } => socket.local_addr().ok(),
            _ => None,
        }
    }

    /// Whether the link has one peer (`udpout`, TCP, serial): everything
    /// sent goes there. A `udpin` link sends to the address it is given.
    pub fn has_fixed_peer(&self) -> bool {
        // An in-memory link is addressed like `udpin` (see `Link::memory`).
        !matches!(
            self.transport,
            Transport::Udp {
                fixed_peer: None,
                ..
            } | Transport::Memory(_)
        )
    }

    /// Sends one frame to `to` (a `udpin` link) or to the link's one peer.
    /// A `udpin` link given no address drops it (there is nobody to send
    /// to) and says so with `Ok(false)`.
    pub fn send(&mut self, frame: &[u8], to: Option<SocketAddr>) -> io::Result<bool> {
        match &mut self.transport {
            Transport::Udp { socket, fixed_peer } => match fixed_peer.or(to) {
                Some(p) => socket.send_to(frame, p).map(|_| true),
                None => Ok(false),
            },
            Transport::Tcp(s) => s.write_all(frame).map(|()| true),
            Transport::Serial(p) => p.write_all(frame).map(|()| true),
            Transport::Memory(peer) => Ok(to.map(|a| peer.take(frame, a)).is_some()),
        }
    }

    /// An in-memory link to `peer`, addressed like `udpin`.
    pub fn memory(peer: Box<dyn MemoryPeer>, name: &str) -> Self {
        Self {
            transport: Transport::Memory(peer),
            name: name.into(),
            buf: vec![0; READ_CHUNK],
        }
    }

    /// A link over an already open serial port (one end of a pseudo-terminal
    /// pair, say).
    pub fn from_serial(port: Box<dyn serialport::SerialPort>, name: &str) -> Self {
        Self {
            transport: Transport::Serial(port),
            name: name.into(),
            buf: vec![0; READ_CHUNK],
        }
    }

    /// Receives what arrives within `timeout` (below 1 ms: what has arrived): one datagram,
    /// or the bytes a stream had; empty on timeout. `datagram` says whether
    /// the bytes end a datagram (so a frame cut short can be counted).
    pub fn recv(&mut self, timeout: Duration) -> io::Result<Received<'_>> {
        // Socket timeouts round up to the kernel's tick (4 ms at HZ=250):
        // below a millisecond, poll instead.
        let poll = timeout < Duration::from_millis(1);
        let mut from = None;
        let n = match &mut self.transport {
            Transport::Udp { socket, .. } => {
                socket.set_nonblocking(poll)?;
                if !poll {
                    socket.set_read_timeout(Some(timeout))?;
                }
                match socket.recv_from(&mut self.buf) {
                    Ok((n, sender)) => {
                        from = Some(sender);
                        n
                    }
                    Err(e) if is_timeout(&e) => 0,
                    Err(e) => return Err(e),
                }
            }
            Transport::Tcp(s) => {
                s.set_nonblocking(poll)?;
                if !poll {
                    s.set_read_timeout(Some(timeout))?;
                }
                match s.read(&mut self.buf) {
                    Ok(0) => return Err(io::ErrorKind::UnexpectedEof.into()),
                    Ok(n) => n,
                    Err(e) if is_timeout(&e) => 0,
                    Err(e) => return Err(e),
                }
            }
            Transport::Serial(p) => {
                p.set_timeout(if poll { Duration::ZERO } else { timeout })
                    .map_err(io::Error::other)?;
                match p.read(&mut self.buf) {
                    Ok(n) => n,
                    Err(e) if is_timeout(&e) => 0,
                    Err(e) => return Err(e),
                }
            }
            Transport::Memory(peer) => match peer.give(timeout) {
                Some((bytes, sender)) => {
                    let n = bytes.len().min(self.buf.len());
                    if let (Some(dst), Some(src)) = (self.buf.get_mut(..n), bytes.get(..n)) {
                        dst.copy_from_slice(src);
                    }
                    from = Some(sender);
                    n
                }
                None => 0,
            },
        };
        let datagram = matches!(self.transport, Transport::Udp { .. } | Transport::Memory(_));
        Ok(Received {
            bytes: self.buf.get(..n).unwrap_or_default(),
            datagram,
            from,
        })
    }
}

/// Bytes from one [`Link::recv`].
#[derive(Debug)]
pub struct Received<'a> {
    /// What arrived (empty on timeout).
    pub bytes: &'a [u8],
    /// The bytes were one whole datagram.
    pub datagram: bool,
    /// The datagram's sender (UDP only).
    pub from: Option<SocketAddr>,
}

fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn udp_in_sends_where_it_is_told_and_names_each_sender() {
        let mut server = Link::open("udpin:127.0.0.1:0").unwrap();
        assert!(!server.has_fixed_peer());
        let port = server.local_udp_address().unwrap().port();
        assert!(!server.send(b"nobody yet", None).unwrap());
        let mut client = Link::open(&format!("udpout:127.0.0.1:{port}")).unwrap();
        assert!(client.has_fixed_peer());
        assert!(client.send(b"hello", None).unwrap());
        let got = server.recv(Duration::from_secs(2)).unwrap();
        assert_eq!(got.bytes, b"hello");
        assert!(got.datagram);
        let from = got.from.unwrap();
        assert_eq!(from.port(), client.local_udp_address().unwrap().port());
        assert!(server.send(b"back", Some(from)).unwrap());
        assert_eq!(client.recv(Duration::from_secs(2)).unwrap().bytes, b"back");
    }

    #[test]
    fn a_quiet_link_times_out_empty() {
        let mut server = Link::open("udpin:127.0.0.1:0").unwrap();
        assert!(server
            .recv(Duration::from_millis(5))
            .unwrap()
            .bytes
            .is_empty());
    }

    #[test]
    fn open_errors_name_the_string() {
        let e = Link::open("udpin:0.0.0.0").unwrap_err().to_string();
        assert!(e.contains("udpin:0.0.0.0"), "{e}");
        let e = Link::open("serial:/dev/does-not-exist:57600")
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot open"), "{e}");
    }
}
