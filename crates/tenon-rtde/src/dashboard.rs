//! The dashboard server client (TCP 29999): one `\n`-terminated line per command, one line
//! back (docs/research/protocols.md 2.1).

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use crate::client::connect_tcp;
use crate::error::UrError;

/// A dashboard connection.
#[derive(Debug)]
pub struct Dashboard {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    peer: String,
    /// The welcome line.
    pub welcome: String,
}

impl Dashboard {
    /// Connects and reads the welcome line.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> Result<Self, UrError> {
        let stream = connect_tcp(addr, timeout)?;
        let io = |source| UrError::Io {
            context: format!("dashboard {addr}"),
            source,
        };
        stream.set_read_timeout(Some(timeout)).map_err(io)?;
        let writer = stream.try_clone().map_err(io)?;
        let mut d = Self {
            reader: BufReader::new(stream),
            writer,
            peer: addr.to_string(),
            welcome: String::new(),
        };
        d.welcome = d.read_line("the welcome line")?;
        Ok(d)
    }

    fn read_line(&mut self, what: &str) -> Result<String, UrError> {
        let mut line = String::new();
        match self.reader.read_line(&mut line) {
            Ok(0) => Err(UrError::Closed(self.peer.clone())),
            Ok(_) => Ok(line.trim_end_matches(['\n', '\r']).to_string()),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                Err(UrError::Timeout {
                    what: format!("{what} from the dashboard at {}", self.peer),
                    after: self
                        .reader
                        .get_ref()
                        .read_timeout()
                        .ok()
                        .flatten()
                        .unwrap_or_default(),
                })
            }
            Err(source) => Err(UrError::Io {
                context: format!("reading the dashboard at {}", self.peer),
                source,
            }),
        }
    }

    /// Sends `command` and returns the reply line.
    pub fn command(&mut self, command: &str) -> Result<String, UrError> {
        if command.contains('\n') {
            return Err(UrError::Argument(format!(
                "dashboard command {command:?} has a newline"
            )));
        }
        self.writer
            .write_all(format!("{command}\n").as_bytes())
            .map_err(|source| UrError::Io {
                context: format!("writing to the dashboard at {}", self.peer),
                source,
            })?;
        self.read_line(&format!("the reply to {command:?}"))
    }

    /// PolyScope's version `[major, minor, bugfix, build]`, from `URSoftware 5.11.1.108318 (…)`.
    pub fn polyscope_version(&mut self) -> Result<[u32; 4], UrError> {
        let reply = self.command("PolyscopeVersion")?;
        parse_version(&reply).ok_or_else(|| UrError::Dashboard(format!("no version in {reply:?}")))
    }

    /// Stops the running program; the reply must be `Stopped`.
    pub fn stop(&mut self) -> Result<(), UrError> {
        let reply = self.command("stop")?;
        if reply == "Stopped" {
            Ok(())
        } else {
            Err(UrError::Dashboard(format!("stop answered {reply:?}")))
        }
    }

    /// Whether the robot is in remote control (PolyScope 5.6 and later).
    pub fn is_in_remote_control(&mut self) -> Result<bool, UrError> {
        let reply = self.command("is in remote control")?;
        match reply.trim() {
            "true" => Ok(true),
            "false" => Ok(false),
            _ => Err(UrError::Dashboard(format!(
                "is in remote control answered {reply:?}"
            ))),
        }
    }

    /// Releases a protective stop (it must have lasted 5 s on a real robot).
    pub fn unlock_protective_stop(&mut self) -> Result<(), UrError> {
        let reply = self.command("unlock protective stop")?;
        if reply.starts_with("Protective stop releasing") {
            Ok(())
        } else {
            Err(UrError::Dashboard(format!(
                "unlock protective stop answered {reply:?}"
            )))
        }
    }

    /// Closes a safety popup.
    pub fn close_safety_popup(&mut self) -> Result<String, UrError> {
        self.command("close safety popup")
    }
}

/// The first `a.b.c.d` in `text`.
pub fn parse_version(text: &str) -> Option<[u32; 4]> {
    text.split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .filter_map(|tok| {
            let parts: Vec<&str> = tok.split('.').collect();
            if parts.len() != 4 {
                return None;
            }
            let mut v = [0u32; 4];
            for (slot, p) in v.iter_mut().zip(&parts) {
                *slot = p.parse().ok()?;
            }
            Some(v)
        })
        .next()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polyscope_version_parses_from_the_reply_line() {
        assert_eq!(
            parse_version("URSoftware 5.11.1.108318 (Dec 14 2021)"),
            Some([5, 11, 1, 108318])
        );
        assert_eq!(parse_version("URSoftware 5.11 (Dec)"), None);
        assert_eq!(parse_version(""), None);
    }
}
