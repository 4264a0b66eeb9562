//! The RTDE client: one TCP connection to port 30004, with an explicit state.
//!
//! ```text
//! Connected --negotiate--> Negotiated --setup_outputs/inputs--> Configured --start--> Streaming
//!                                                      ^                               |
//!                                                      +------------pause--------------+
//! ```
//!
//! Replies are matched by package type. Once streaming, output data packages keep arriving
//! between a request and its reply; those are kept, not lost. [`RtdeClient::latest_output`]
//! drains what the socket holds and returns the newest package, which is what a control loop
//! wants after it has been busy; [`RtdeClient::next_output`] returns them one by one.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use crate::error::UrError;
use crate::package::{Package, Sender, frame_len};
use crate::recipe::Recipe;
use crate::types::Value;

pub use crate::state::ClientState;

/// Time limits of a connection. Every wait in the client has one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timeouts {
    /// TCP connect. Default 2 s.
    pub connect: Duration,
    /// A reply to a setup, start or pause request. Default 2 s.
    pub reply: Duration,
    /// The next output package once streaming (ur_rtde gives up after 2.5 s). Default 1 s.
    pub data: Duration,
}

impl Default for Timeouts {
    fn default() -> Self {
        Self {
            connect: Duration::from_secs(2),
            reply: Duration::from_secs(2),
            data: Duration::from_secs(1),
        }
    }
}

/// Resolves `host:port` to its first address.
pub fn resolve(host: &str, port: u16) -> Result<SocketAddr, UrError> {
    (host, port)
        .to_socket_addrs()
        .map_err(|source| UrError::Io {
            context: format!("resolving {host}:{port}"),
            source,
        })?
        .next()
        .ok_or_else(|| UrError::Config(format!("{host}:{port} resolves to no address")))
}

/// Connects with a time limit.
pub fn connect_tcp(addr: SocketAddr, timeout: Duration) -> Result<TcpStream, UrError> {
    let s = TcpStream::connect_timeout(&addr, timeout).map_err(|source| UrError::Io {
        context: format!("connecting to {addr}"),
        source,
    })?;
    s.set_nodelay(true).map_err(|source| UrError::Io {
        context: format!("setting TCP_NODELAY on {addr}"),
        source,
    })?;
    Ok(s)
}

/// An RTDE connection.
#[derive(Debug)]
pub struct RtdeClient {
    stream: TcpStream,
    peer: String,
    buf: Vec<u8>,
    version: u16,
    state: ClientState,
    timeouts: Timeouts,
    /// Output data packages that arrived while waiting for a reply.
    pending: VecDeque<Vec<u8>>,
    output: Option<Recipe>,
}

impl RtdeClient {
    /// Opens the TCP connection.
    pub fn connect(addr: SocketAddr, timeouts: Timeouts) -> Result<Self, UrError> {
        let stream = connect_tcp(addr, timeouts.connect)?;
        Ok(Self {
            stream,
            peer: addr.to_string(),
            buf: Vec::with_capacity(1 << 16),
            version: 1,
            state: ClientState::Connected,
            timeouts,
            pending: VecDeque::new(),
            output: None,
        })
    }

    /// Closes the connection (the controller then frees its input fields).
    pub fn close(&mut self) {
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
        self.state = ClientState::Disconnected;
    }

    /// The state.
    pub fn state(&self) -> ClientState {
        self.state
    }

    /// The agreed protocol version.
    pub fn protocol_version(&self) -> u16 {
        self.version
    }

    /// The output recipe, once set up.
    pub fn output_recipe(&self) -> Option<&Recipe> {
        self.output.as_ref()
    }

    fn io(&mut self, what: &str, source: std::io::Error) -> UrError {
        self.state = ClientState::Disconnected;
        UrError::Io {
            context: format!("{what} {}", self.peer),
            source,
        }
    }

    fn need(
        &self,
        call: &'static str,
        ok: &[ClientState],
        needs: &'static str,
    ) -> Result<(), UrError> {
        if ok.contains(&self.state) {
            Ok(())
        } else {
            Err(UrError::State {
                state: self.state,
                call,
                needs,
            })
        }
    }

    fn send(&mut self, p: &Package) -> Result<(), UrError> {
        let bytes = p.encode(self.version).map_err(|source| UrError::Codec {
            peer: self.peer.clone(),
            source,
        })?;
        if let Err(e) = self.stream.write_all(&bytes) {
            return Err(self.io("writing to", e));
        }
        Ok(())
    }

    /// Reads from the socket until one whole frame is buffered or `deadline` passes.
    fn read_frame(&mut self, deadline: Instant, what: &str) -> Result<Vec<u8>, UrError> {
        loop {
            match frame_len(&self.buf) {
                Ok(Some(n)) => return Ok(self.buf.drain(..n).collect()),
                Ok(None) => {}
                Err(source) => {
                    self.state = ClientState::Disconnected;
                    return Err(UrError::Codec {
                        peer: self.peer.clone(),
                        source,
                    });
                }
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(UrError::Timeout {
                    what: what.into(),
                    after: deadline.saturating_duration_since(now),
                });
            }
            let left = deadline - now;
            if let Err(e) = self
                .stream
                .set_read_timeout(Some(left.max(Duration::from_millis(1))))
            {
                return Err(self.io("setting a timeout on", e));
            }
            let mut chunk = [0u8; 8192];
            match self.stream.read(&mut chunk) {
                Ok(0) => {
                    self.state = ClientState::Disconnected;
                    return Err(UrError::Closed(self.peer.clone()));
                }
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(self.io("reading from", e)),
            }
        }
    }

    fn decode(&mut self, frame: &[u8]) -> Result<Package, UrError> {
        Package::decode(frame, Sender::Controller, self.version).map_err(|source| {
            self.state = ClientState::Disconnected;
            UrError::Codec {
                peer: self.peer.clone(),
                source,
            }
        })
    }

    /// Sends `request` and waits for the reply of the same type. Data packages that arrive
    /// first are queued; text messages are logged.
    fn request(&mut self, request: &Package, what: &str) -> Result<Package, UrError> {
        self.send(request)?;
        let deadline = Instant::now() + self.timeouts.reply;
        let full_what = format!("the reply to {what} from {}", self.peer);
        loop {
            let frame = self.read_frame(deadline, &full_what).map_err(|e| match e {
                UrError::Timeout { what, .. } => UrError::Timeout {
                    what,
                    after: self.timeouts.reply,
                },
                e => e,
            })?;
            let p = self.decode(&frame)?;
            match p {
                Package::Data { .. } => self.pending.push_back(frame),
                Package::TextMessage {
                    message, source, ..
                } => tracing::warn!(peer = %self.peer, %source, "controller says: {message}"),
                p if p.kind() == request.kind() => return Ok(p),
                other => {
                    return Err(UrError::Protocol(format!(
                        "expected the reply to {what}, got {other:?}"
                    )));
                }
            }
        }
    }

    /// Agrees on protocol `version` (2 gives output frequencies and recipe ids).
    pub fn negotiate(&mut self, version: u16) -> Result<(), UrError> {
        self.need("negotiate", &[ClientState::Connected], "just connected")?;
        match self.request(
            &Package::RequestProtocolVersion { version },
            "the protocol version request",
        )? {
            Package::ProtocolVersionReply { accepted: true } => {
                self.version = version;
                self.state = ClientState::Negotiated;
                Ok(())
            }
            _ => Err(UrError::Refused(format!("RTDE protocol version {version}"))),
        }
    }

    /// The controller's software version `(major, minor, bugfix, build)`.
    pub fn controller_version(&mut self) -> Result<[u32; 4], UrError> {
        match self.request(
            &Package::GetUrControlVersion,
            "the URControl version request",
        )? {
            Package::UrControlVersion {
                major,
                minor,
                bugfix,
                build,
            } => Ok([major, minor, bugfix, build]),
            other => Err(UrError::Protocol(format!("version reply {other:?}"))),
        }
    }

    /// Sets up the output recipe at `frequency_hz` (ignored in protocol version 1).
    pub fn setup_outputs(&mut self, frequency_hz: f64, names: &[&str]) -> Result<Recipe, UrError> {
        self.need(
            "setup_outputs",
            &[ClientState::Negotiated, ClientState::Configured],
            "negotiated and not streaming",
        )?;
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        let req = Package::SetupOutputs {
            frequency_hz: Some(frequency_hz),
            names: names.clone(),
        };
        match self.request(&req, "the output setup")? {
            Package::SetupOutputsReply { recipe_id, types } => {
                let r = Recipe::from_reply(recipe_id.unwrap_or(1), &names, &types)?;
                if recipe_id == Some(0) {
                    // Every field exists, yet the controller refused: the frequency or the
                    // recipe's size.
                    return Err(UrError::Protocol(format!(
                        "the controller refused the output setup at {frequency_hz} Hz \
                         (recipe id 0): a frequency outside what it streams, or more fields \
                         than one package holds"
                    )));
                }
                self.output = Some(r.clone());
                self.state = ClientState::Configured;
                Ok(r)
            }
            other => Err(UrError::Protocol(format!("output setup reply {other:?}"))),
        }
    }

    /// Sets up an input recipe.
    pub fn setup_inputs(&mut self, names: &[String]) -> Result<Recipe, UrError> {
        self.need(
            "setup_inputs",
            &[ClientState::Negotiated, ClientState::Configured],
            "negotiated and not streaming",
        )?;
        let req = Package::SetupInputs {
            names: names.to_vec(),
        };
        match self.request(&req, "an input setup")? {
            Package::SetupInputsReply { recipe_id, types } => {
                let r = Recipe::from_reply(recipe_id, names, &types)?;
                if recipe_id == 0 {
                    return Err(UrError::Refused(format!("input recipe {names:?}")));
                }
                self.state = ClientState::Configured;
                Ok(r)
            }
            other => Err(UrError::Protocol(format!("input setup reply {other:?}"))),
        }
    }

    /// Starts streaming.
    pub fn start(&mut self) -> Result<(), UrError> {
        self.need("start", &[ClientState::Configured], "configured")?;
        match self.request(&Package::Start, "start")? {
            Package::StartReply { accepted: true } => {
                self.state = ClientState::Streaming;
                Ok(())
            }
            _ => Err(UrError::Refused("to start streaming".into())),
        }
    }

    /// Pauses streaming; the recipes stay.
    pub fn pause(&mut self) -> Result<(), UrError> {
        self.need("pause", &[ClientState::Streaming], "streaming")?;
        match self.request(&Package::Pause, "pause")? {
            Package::PauseReply { accepted: true } => {
                self.state = ClientState::Configured;
                self.pending.clear();
                Ok(())
            }
            _ => Err(UrError::Refused("to pause streaming".into())),
        }
    }

    /// Sends one input data package for `recipe`.
    pub fn send_inputs(&mut self, recipe: &Recipe, values: &[Value]) -> Result<(), UrError> {
        self.need(
            "send_inputs",
            &[ClientState::Configured, ClientState::Streaming],
            "configured",
        )?;
        let payload = recipe.encode(values).map_err(|source| UrError::Codec {
            peer: self.peer.clone(),
            source,
        })?;
        self.send(&Package::Data {
            recipe_id: Some(recipe.id),
            payload,
        })
    }

    fn values_of(&mut self, frame: &[u8]) -> Result<Option<Vec<Value>>, UrError> {
        match self.decode(frame)? {
            Package::Data { payload, .. } => {
                let Some(recipe) = self.output.as_ref() else {
                    return Err(UrError::Protocol("data before an output recipe".into()));
                };
                let v = recipe.decode(&payload).map_err(|source| UrError::Codec {
                    peer: self.peer.clone(),
                    source,
                })?;
                Ok(Some(v))
            }
            Package::TextMessage {
                message, source, ..
            } => {
                tracing::warn!(peer = %self.peer, %source, "controller says: {message}");
                Ok(None)
            }
            other => Err(UrError::Protocol(format!(
                "unexpected package while streaming: {other:?}"
            ))),
        }
    }

    /// The next output package, in order.
    pub fn next_output(&mut self) -> Result<Vec<Value>, UrError> {
        self.need("next_output", &[ClientState::Streaming], "streaming")?;
        let deadline = Instant::now() + self.timeouts.data;
        loop {
            let frame = match self.pending.pop_front() {
                Some(f) => f,
                None => {
                    let what = format!("an output package from {}", self.peer);
                    self.read_frame(deadline, &what).map_err(|e| match e {
                        UrError::Timeout { what, .. } => UrError::Timeout {
                            what,
                            after: self.timeouts.data,
                        },
                        e => e,
                    })?
                }
            };
            if let Some(v) = self.values_of(&frame)? {
                return Ok(v);
            }
        }
    }

    /// The newest output package: everything already received is read and all but the last
    /// package dropped; if nothing is waiting, the next one.
    pub fn latest_output(&mut self) -> Result<Vec<Value>, UrError> {
        self.need("latest_output", &[ClientState::Streaming], "streaming")?;
        if let Err(e) = self.stream.set_nonblocking(true) {
            return Err(self.io("setting non-blocking on", e));
        }
        let mut chunk = [0u8; 16384];
        let drained = loop {
            match self.stream.read(&mut chunk) {
                Ok(0) => break Err(UrError::Closed(self.peer.clone())),
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == ErrorKind::WouldBlock => break Ok(()),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => break Err(self.io("reading from", e)),
            }
        };
        if let Err(e) = self.stream.set_nonblocking(false) {
            return Err(self.io("setting blocking on", e));
        }
        if let Err(e) = drained {
            self.state = ClientState::Disconnected;
            return Err(e);
        }
        let mut last = None;
        while let Some(f) = self.pending.pop_front() {
            last = Some(f);
        }
        loop {
            match frame_len(&self.buf) {
                Ok(Some(n)) => {
                    let f: Vec<u8> = self.buf.drain(..n).collect();
                    if f.get(2) == Some(&crate::package::kind::DATA_PACKAGE) {
                        last = Some(f);
                    } else {
                        self.values_of(&f)?;
                    }
                }
                Ok(None) => break,
                Err(source) => {
                    self.state = ClientState::Disconnected;
                    return Err(UrError::Codec {
                        peer: self.peer.clone(),
                        source,
                    });
                }
            }
        }
        match last {
            Some(f) => match self.values_of(&f)? {
                Some(v) => Ok(v),
                None => self.next_output(),
            },
            None => self.next_output(),
        }
    }
}
