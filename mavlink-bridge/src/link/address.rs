//! Connection strings as the MAVLink ecosystem writes them (MAVSDK,
//! mavlink-router, pymavlink): `udpin:0.0.0.0:14540`, `udpout:127.0.0.1:14550`,
//! `tcpout:127.0.0.1:5760`, `serial:/dev/ttyACM0:921600`.

use core::fmt;

/// Where and how to connect.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkAddress<'a> {
    /// Listen on `host:port`; reply to whoever sent the last datagram.
    UdpIn {
        /// Local address to bind.
        host: &'a str,
        /// Local port.
        port: u16,
    },
    /// Send to `host:port` from an ephemeral port.
    UdpOut {
        /// Remote host.
        host: &'a str,
        /// Remote port.
        port: u16,
    },
    /// Connect to a TCP server (ArduPilot SITL listens on 5760).
    TcpOut {
        /// Remote host.
        host: &'a str,
        /// Remote port.
        port: u16,
    },
    /// A serial device at a baud rate.
    Serial {
        /// Device path.
        path: &'a str,
        /// Baud rate.
        baud: u32,
    },
}

/// Why a connection string was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AddressError {
    /// No `scheme:` prefix the bridge knows.
    UnknownScheme,
    /// The part after the scheme is not `host:port` / `path:baud`.
    MissingPort,
    /// Host or device path is empty.
    EmptyHost,
    /// The port is not a number in 1..=65535.
    BadPort,
    /// The baud rate is not a positive number.
    BadBaud,
}

impl fmt::Display for AddressError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let what = match self {
            Self::UnknownScheme => "unknown scheme",
            Self::MissingPort => "expected HOST:PORT (or PATH:BAUD for serial)",
            Self::EmptyHost => "empty host or device path",
            Self::BadPort => "port must be a number in 1..=65535 (0 only for udpin)",
            Self::BadBaud => "baud rate must be a positive number",
        };
        write!(
            f,
            "{what}; use udpin:HOST:PORT, udpout:HOST:PORT, tcpout:HOST:PORT or serial:PATH:BAUD"
        )
    }
}

impl core::error::Error for AddressError {}

impl<'a> LinkAddress<'a> {
    /// Parses a connection string.
    pub fn parse(s: &'a str) -> Result<Self, AddressError> {
        let (scheme, rest) = s.split_once(':').ok_or(AddressError::UnknownScheme)?;
        let (host, last) = rest.rsplit_once(':').ok_or(AddressError::MissingPort)?;
        if host.is_empty() {
            return Err(AddressError::EmptyHost);
        }
        let port = || match last.parse::<u16>() {
            Ok(p) if p > 0 => Ok(p),
            _ => Err(AddressError::BadPort),
        };
        match scheme {
            // Port 0 asks the OS for a free port (tests, a SITL's side).
            "udpin" => Ok(Self::UdpIn {
                host,
                port: last.parse().map_err(|_| AddressError::BadPort)?,
            }),
            "udpout" => Ok(Self::UdpOut {
                host,
                port: port()?,
            }),
            "tcpout" => Ok(Self::TcpOut {
                host,
                port: port()?,
            }),
            "serial" => match last.parse::<u32>() {
                Ok(baud) if baud > 0 => Ok(Self::Serial { path: host, baud }),
                _ => Err(AddressError::BadBaud),
            },
            _ => Err(AddressError::UnknownScheme),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ecosystem_strings_parse() {
        assert_eq!(
            LinkAddress::parse("udpin:0.0.0.0:14540"),
            Ok(LinkAddress::UdpIn {
                host: "0.0.0.0",
                port: 14540
            })
        );
        assert_eq!(
            LinkAddress::parse("udpout:127.0.0.1:14550"),
            Ok(LinkAddress::UdpOut {
                host: "127.0.0.1",
                port: 14550
            })
        );
        assert_eq!(
            LinkAddress::parse("tcpout:localhost:5760"),
            Ok(LinkAddress::TcpOut {
                host: "localhost",
                port: 5760
            })
        );
        assert_eq!(
            LinkAddress::parse("serial:/dev/ttyACM0:921600"),
            Ok(LinkAddress::Serial {
                path: "/dev/ttyACM0",
                baud: 921_600
            })
        );
    }

    #[test]
    fn bad_strings_say_why() {
        use AddressError::*;
        for (s, e) in [
            ("", UnknownScheme),
            ("udp:1.2.3.4:5", UnknownScheme),
            ("udpin:14540", MissingPort),
            ("udpin::14540", EmptyHost),
            ("udpout:127.0.0.1:0", BadPort),
            ("udpin:0.0.0.0:70000", BadPort),
            ("udpout:127.0.0.1:x", BadPort),
            ("serial:/dev/ttyUSB0:fast", BadBaud),
            ("serial:/dev/ttyUSB0:0", BadBaud),
        ] {
            assert_eq!(LinkAddress::parse(s), Err(e), "{s}");
        }
    }
}
