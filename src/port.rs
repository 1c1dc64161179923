//! The URL of a port, as `--link` and an `[[input]]` table's `url` give it: parsed and shown
//! again. PURE (the ports are opened by [`crate::link`]); here so that the decoders of
//! [`crate::inputs`] can name where their bytes come from without depending on the tasks that
//! read them.

/// A parsed link URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkSpec {
    UdpOut(String),
    UdpIn(String),
    TcpIn(String),
    TcpOut(String),
    Serial { device: String, baud: u32 },
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("link '{url}': {why}")]
pub struct LinkError {
    pub url: String,
    pub why: String,
}

impl std::str::FromStr for LinkSpec {
    type Err = LinkError;
    fn from_str(url: &str) -> Result<Self, LinkError> {
        let err = |why: &str| LinkError {
            url: url.to_string(),
            why: why.to_string(),
        };
        let (scheme, rest) = url
            .split_once(':')
            .ok_or_else(|| err("expected SCHEME:ADDRESS (udpout, udpin, tcpin, tcpout, serial)"))?;
        let host_port = |rest: &str| -> Result<String, LinkError> {
            let (host, port) = rest
                .rsplit_once(':')
                .ok_or_else(|| err("expected HOST:PORT"))?;
            let port: u16 = port
                .parse()
                .map_err(|_| err("the port is not a number from 1 to 65535"))?;
            if host.is_empty() || port == 0 {
                return Err(err("expected HOST:PORT"));
            }
            Ok(format!("{host}:{port}"))
        };
        match scheme {
            "udpout" | "udp" => Ok(LinkSpec::UdpOut(host_port(rest)?)),
            "udpin" => Ok(LinkSpec::UdpIn(host_port(rest)?)),
            "tcpin" => Ok(LinkSpec::TcpIn(host_port(rest)?)),
            "tcpout" | "tcp" => Ok(LinkSpec::TcpOut(host_port(rest)?)),
            "serial" => {
                let (device, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| err("expected serial:DEVICE:BAUD"))?;
                let baud: u32 = baud
                    .parse()
                    .map_err(|_| err("the baud rate is not a number"))?;
                if device.is_empty() || baud == 0 {
                    return Err(err("expected serial:DEVICE:BAUD"));
                }
                Ok(LinkSpec::Serial {
                    device: device.to_string(),
                    baud,
                })
            }
            _ => Err(err("unknown scheme (udpout, udpin, tcpin, tcpout, serial)")),
        }
    }
}

impl std::fmt::Display for LinkSpec {
    /// The URL it was parsed from.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkSpec::UdpOut(a) => write!(f, "udpout:{a}"),
            LinkSpec::UdpIn(a) => write!(f, "udpin:{a}"),
            LinkSpec::TcpIn(a) => write!(f, "tcpin:{a}"),
            LinkSpec::TcpOut(a) => write!(f, "tcpout:{a}"),
            LinkSpec::Serial { device, baud } => write!(f, "serial:{device}:{baud}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_parse_and_bad_ones_say_why() {
        assert_eq!(
            "udpout:127.0.0.1:14550".parse::<LinkSpec>(),
            Ok(LinkSpec::UdpOut("127.0.0.1:14550".into()))
        );
        assert_eq!(
            "udpin:0.0.0.0:14551".parse::<LinkSpec>(),
            Ok(LinkSpec::UdpIn("0.0.0.0:14551".into()))
        );
        assert_eq!(
            "serial:/dev/ttyUSB0:57600".parse::<LinkSpec>(),
            Ok(LinkSpec::Serial {
                device: "/dev/ttyUSB0".into(),
                baud: 57600
            })
        );
        for url in [
            "udpout:127.0.0.1:14550",
            "tcpin:0.0.0.0:5760",
            "serial:/dev/ttyUSB0:57600",
        ] {
            assert_eq!(url.parse::<LinkSpec>().unwrap().to_string(), url);
        }
        let e = "udpout:127.0.0.1:99999".parse::<LinkSpec>().unwrap_err();
        assert!(e.to_string().contains("port"), "{e}");
        assert!("carrier-pigeon:x"
            .parse::<LinkSpec>()
            .unwrap_err()
            .to_string()
            .contains("unknown scheme"));
        assert!("serial:/dev/ttyS0".parse::<LinkSpec>().is_err());
    }
}
