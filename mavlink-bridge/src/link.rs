//! Transports: UDP (in and out), TCP client and serial, behind one type that
//! sends byte frames and receives with a timeout, so nothing blocks forever.

use crate::address::{AddressError, LinkAddress};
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
        /// Where to send: fixed for `udpout`; for `udpin`, the last sender
        /// whose datagram held a valid frame (so noise cannot steal the link).
        peer: Option<SocketAddr>,
        fixed_peer: bool,
        last_sender: Option<SocketAddr>,
    },
    Tcp(TcpStream),
    Serial(Box<dyn serialport::SerialPort>),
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
                peer: None,
                fixed_peer: false,
                last_sender: None,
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
                    peer: Some(peer),
                    fixed_peer: true,
                    last_sender: None,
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

    /// Sends one frame. A `udpin` link that has heard nobody yet drops it
    /// (there is nobody to send to) and says so with `Ok(false)`.
    pub fn send(&mut self, frame: &[u8]) -> io::Result<bool> {
        match &mut self.transport {
            Transport::Udp { socket, peer, .. } => match peer {
                Some(p) => socket.send_to(frame, *p).map(|_| true),
                None => Ok(false),
            },
            Transport::Tcp(s) => s.write_all(frame).map(|()| true),
            Transport::Serial(p) => p.write_all(frame).map(|()| true),
        }
    }

    /// A `udpin` link replies to the sender of the last datagram from now
    /// on (the endpoint calls this once the datagram held a valid frame).
    pub fn adopt_last_sender(&mut self) {
        if let Transport::Udp {
            peer,
            fixed_peer: false,
            last_sender: Some(from),
            ..
        } = &mut self.transport
        {
            *peer = Some(*from);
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
        let n = match &mut self.transport {
            Transport::Udp {
                socket,
                last_sender,
                ..
            } => {
                socket.set_nonblocking(poll)?;
                if !poll {
                    socket.set_read_timeout(Some(timeout))?;
                }
                match socket.recv_from(&mut self.buf) {
                    Ok((n, from)) => {
                        *last_sender = Some(from);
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
        };
        let datagram = matches!(self.transport, Transport::Udp { .. });
        Ok(Received {
            bytes: self.buf.get(..n).unwrap_or_default(),
            datagram,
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
    fn udp_in_replies_to_whoever_spoke_last() {
        let mut server = Link::open("udpin:127.0.0.1:0").unwrap();
        let port = server.local_udp_address().unwrap().port();
        assert!(!server.send(b"nobody yet").unwrap());
        let mut client = Link::open(&format!("udpout:127.0.0.1:{port}")).unwrap();
        assert!(client.send(b"hello").unwrap());
        let got = server.recv(Duration::from_secs(2)).unwrap();
        assert_eq!(got.bytes, b"hello");
        assert!(got.datagram);
        assert!(!server.send(b"not adopted yet").unwrap());
        server.adopt_last_sender();
        assert!(server.send(b"back").unwrap());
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
