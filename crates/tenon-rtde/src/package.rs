//! RTDE framing and packages (docs/research/protocols.md 1.1 and 1.2), for both ends of the connection.
//!
//! Every package is
//!
//! ```text
//! offset 0  u16  package size, including this 3-byte header (big-endian)
//! offset 2  u8   package type
//! offset 3  ...  payload
//! ```
//!
//! Framing is split in two, as mini-redis does: [`frame_len`] says whether a whole package is
//! buffered (`Ok(None)` is the normal "not yet"), and [`Package::decode`] parses one. Requests
//! and replies share type bytes, so decoding needs to know who sent the package
//! ([`Sender`]) and the negotiated protocol version. Neither function panics, whatever the
//! bytes (a property test feeds them noise).

use crate::error::CodecError;

/// Bytes in the header.
pub const HEADER_LEN: usize = 3;

/// Package type bytes.
pub mod kind {
    /// `V`: request protocol version.
    pub const REQUEST_PROTOCOL_VERSION: u8 = b'V';
    /// `v`: get URControl version.
    pub const GET_URCONTROL_VERSION: u8 = b'v';
    /// `M`: text message.
    pub const TEXT_MESSAGE: u8 = b'M';
    /// `U`: data package.
    pub const DATA_PACKAGE: u8 = b'U';
    /// `O`: control package setup outputs.
    pub const SETUP_OUTPUTS: u8 = b'O';
    /// `I`: control package setup inputs.
    pub const SETUP_INPUTS: u8 = b'I';
    /// `S`: control package start.
    pub const START: u8 = b'S';
    /// `P`: control package pause.
    pub const PAUSE: u8 = b'P';
}

/// Who sent a package.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sender {
    /// The client (external equipment, "EE").
    Client,
    /// The controller ("CON").
    Controller,
}

/// A TEXT_MESSAGE's severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageLevel {
    /// 0.
    Exception,
    /// 1.
    Error,
    /// 2.
    Warning,
    /// 3.
    Info,
    /// Any other byte.
    Other(u8),
}

impl MessageLevel {
    fn from_byte(b: u8) -> Self {
        match b {
            0 => MessageLevel::Exception,
            1 => MessageLevel::Error,
            2 => MessageLevel::Warning,
            3 => MessageLevel::Info,
            x => MessageLevel::Other(x),
        }
    }
    fn byte(self) -> u8 {
        match self {
            MessageLevel::Exception => 0,
            MessageLevel::Error => 1,
            MessageLevel::Warning => 2,
            MessageLevel::Info => 3,
            MessageLevel::Other(x) => x,
        }
    }
}

/// One RTDE package.
#[derive(Debug, Clone, PartialEq)]
pub enum Package {
    /// `V` request: `u16 version`.
    RequestProtocolVersion {
        /// 1 or 2.
        version: u16,
    },
    /// `V` reply: `u8 accepted`.
    ProtocolVersionReply {
        /// The controller speaks that version.
        accepted: bool,
    },
    /// `v` request: no payload.
    GetUrControlVersion,
    /// `v` reply: `u32 major, minor, bugfix, build`.
    UrControlVersion {
        /// Major (3 = CB-series, 5 = e-Series).
        major: u32,
        /// Minor.
        minor: u32,
        /// Bugfix.
        bugfix: u32,
        /// Build.
        build: u32,
    },
    /// `M`: v2 (and v1 from the client) `u8 len, message, u8 len, source, u8 level`; v1 from
    /// the controller `u8 level, message (rest)` with an empty source.
    TextMessage {
        /// The text.
        message: String,
        /// Who raised it.
        source: String,
        /// Severity.
        level: MessageLevel,
    },
    /// `U`: v2 (and every input package) `u8 recipe id, fields`; v1 outputs carry no id.
    Data {
        /// The recipe, `None` for v1 outputs.
        recipe_id: Option<u8>,
        /// The fields packed back to back in recipe order.
        payload: Vec<u8>,
    },
    /// `O` request: v2 `f64 frequency`, then the comma-separated names (v1: names only).
    SetupOutputs {
        /// Output rate, Hz (`None` in v1).
        frequency_hz: Option<f64>,
        /// The field names, empty names (ur_rtde's trailing comma) dropped.
        names: Vec<String>,
    },
    /// `O` reply: v2 `u8 recipe id`, then the comma-separated types (v1: types only).
    SetupOutputsReply {
        /// The recipe id (`None` in v1).
        recipe_id: Option<u8>,
        /// One type name per requested field, `NOT_FOUND` for unknown ones.
        types: Vec<String>,
    },
    /// `I` request: comma-separated names.
    SetupInputs {
        /// The field names, empty names dropped.
        names: Vec<String>,
    },
    /// `I` reply: `u8 recipe id`, then the types (`NOT_FOUND`, `IN_USE` for refused fields).
    SetupInputsReply {
        /// The recipe id; 0 when the recipe is invalid.
        recipe_id: u8,
        /// One type name per field.
        types: Vec<String>,
    },
    /// `S` request.
    Start,
    /// `S` reply: `u8 accepted`.
    StartReply {
        /// Streaming started.
        accepted: bool,
    },
    /// `P` request.
    Pause,
    /// `P` reply: `u8 accepted`.
    PauseReply {
        /// Streaming paused.
        accepted: bool,
    },
}

/// The length of the first package in `buf` once it is wholly buffered; `Ok(None)` while it is
/// not. A size below the header is an error: the stream cannot be resynchronised after it.
pub fn frame_len(buf: &[u8]) -> Result<Option<usize>, CodecError> {
    if buf.len() < HEADER_LEN {
        return Ok(None);
    }
    let declared = u16::from_be_bytes([buf[0], buf[1]]);
    let size = usize::from(declared);
    if size < HEADER_LEN {
        return Err(CodecError::BadSize { declared });
    }
    Ok((buf.len() >= size).then_some(size))
}

fn ascii(bytes: &[u8], what: &'static str) -> Result<String, CodecError> {
    if !bytes.is_ascii() {
        return Err(CodecError::NotAscii { what });
    }
    Ok(bytes.iter().map(|&b| char::from(b)).collect())
}

/// Splits a names/types list at commas, dropping empty entries: ur_rtde ends every list with
/// a comma, and a real controller accepts that.
fn split_list(bytes: &[u8], what: &'static str) -> Result<Vec<String>, CodecError> {
    Ok(ascii(bytes, what)?
        .split(',')
        .filter(|s| !s.is_empty())
        .map(str::to_owned)
        .collect())
}

fn accepted(payload: &[u8], what: &'static str) -> Result<bool, CodecError> {
    match payload {
        [b] => Ok(*b != 0),
        [] => Err(CodecError::Truncated {
            what,
            need: 1,
            have: 0,
        }),
        [_, rest @ ..] => Err(CodecError::Trailing {
            what,
            extra: rest.len(),
        }),
    }
}

fn empty(payload: &[u8], what: &'static str) -> Result<(), CodecError> {
    if payload.is_empty() {
        Ok(())
    } else {
        Err(CodecError::Trailing {
            what,
            extra: payload.len(),
        })
    }
}

/// Takes `n` bytes off the front.
fn take<'a>(b: &mut &'a [u8], n: usize, what: &'static str) -> Result<&'a [u8], CodecError> {
    if b.len() < n {
        return Err(CodecError::Truncated {
            what,
            need: n,
            have: b.len(),
        });
    }
    let (head, tail) = b.split_at(n);
    *b = tail;
    Ok(head)
}

fn take_u8(b: &mut &[u8], what: &'static str) -> Result<u8, CodecError> {
    Ok(take(b, 1, what)?[0])
}

fn take_u32(b: &mut &[u8], what: &'static str) -> Result<u32, CodecError> {
    let s = take(b, 4, what)?;
    Ok(u32::from_be_bytes([s[0], s[1], s[2], s[3]]))
}

impl Package {
    /// The type byte.
    pub fn kind(&self) -> u8 {
        match self {
            Package::RequestProtocolVersion { .. } | Package::ProtocolVersionReply { .. } => {
                kind::REQUEST_PROTOCOL_VERSION
            }
            Package::GetUrControlVersion | Package::UrControlVersion { .. } => {
                kind::GET_URCONTROL_VERSION
            }
            Package::TextMessage { .. } => kind::TEXT_MESSAGE,
            Package::Data { .. } => kind::DATA_PACKAGE,
            Package::SetupOutputs { .. } | Package::SetupOutputsReply { .. } => kind::SETUP_OUTPUTS,
            Package::SetupInputs { .. } | Package::SetupInputsReply { .. } => kind::SETUP_INPUTS,
            Package::Start | Package::StartReply { .. } => kind::START,
            Package::Pause | Package::PauseReply { .. } => kind::PAUSE,
        }
    }

    /// Parses one whole package (header included, as [`frame_len`] delimited it), sent by
    /// `sender` under protocol `version` (1 or 2; the version request itself is the same in
    /// both).
    pub fn decode(frame: &[u8], sender: Sender, version: u16) -> Result<Package, CodecError> {
        check_header(frame)?;
        let v2 = version >= 2;
        let mut p = &frame[HEADER_LEN..];
        let from_client = sender == Sender::Client;
        let pkg = match (frame[2], from_client) {
            (kind::REQUEST_PROTOCOL_VERSION, true) => {
                let b = take(&mut p, 2, "protocol version request")?;
                empty(p, "protocol version request")?;
                Package::RequestProtocolVersion {
                    version: u16::from_be_bytes([b[0], b[1]]),
                }
            }
            (kind::REQUEST_PROTOCOL_VERSION, false) => Package::ProtocolVersionReply {
                accepted: accepted(p, "protocol version reply")?,
            },
            (kind::GET_URCONTROL_VERSION, true) => {
                empty(p, "URControl version request")?;
                Package::GetUrControlVersion
            }
            (kind::GET_URCONTROL_VERSION, false) => {
                let what = "URControl version reply";
                let v = Package::UrControlVersion {
                    major: take_u32(&mut p, what)?,
                    minor: take_u32(&mut p, what)?,
                    bugfix: take_u32(&mut p, what)?,
                    build: take_u32(&mut p, what)?,
                };
                empty(p, what)?;
                v
            }
            (kind::TEXT_MESSAGE, _) => text_message(p, v2 || from_client)?,
            (kind::DATA_PACKAGE, _) => {
                // v1 outputs have no recipe id; inputs always do.
                let recipe_id = if v2 || from_client {
                    Some(take_u8(&mut p, "data package")?)
                } else {
                    None
                };
                Package::Data {
                    recipe_id,
                    payload: p.to_vec(),
                }
            }
            (kind::SETUP_OUTPUTS, true) => {
                let frequency_hz = if v2 {
                    Some(take_f64(&mut p, "setup outputs")?)
                } else {
                    None
                };
                Package::SetupOutputs {
                    frequency_hz,
                    names: split_list(p, "setup outputs")?,
                }
            }
            (kind::SETUP_OUTPUTS, false) => {
                let recipe_id = if v2 {
                    Some(take_u8(&mut p, "setup outputs reply")?)
                } else {
                    None
                };
                Package::SetupOutputsReply {
                    recipe_id,
                    types: split_list(p, "setup outputs reply")?,
                }
            }
            (kind::SETUP_INPUTS, true) => Package::SetupInputs {
                names: split_list(p, "setup inputs")?,
            },
            (kind::SETUP_INPUTS, false) => Package::SetupInputsReply {
                recipe_id: take_u8(&mut p, "setup inputs reply")?,
                types: split_list(p, "setup inputs reply")?,
            },
            (kind::START, true) => {
                empty(p, "start")?;
                Package::Start
            }
            (kind::START, false) => Package::StartReply {
                accepted: accepted(p, "start reply")?,
            },
            (kind::PAUSE, true) => {
                empty(p, "pause")?;
                Package::Pause
            }
            (kind::PAUSE, false) => Package::PauseReply {
                accepted: accepted(p, "pause reply")?,
            },
            (other, _) => return Err(CodecError::UnknownType(other)),
        };
        Ok(pkg)
    }

    /// The package's bytes, header included, under protocol `version` (1 or 2).
    pub fn encode(&self, version: u16) -> Result<Vec<u8>, CodecError> {
        let v2 = version >= 2;
        let mut out = vec![0, 0, self.kind()];
        match self {
            Package::RequestProtocolVersion { version } => {
                out.extend_from_slice(&version.to_be_bytes())
            }
            Package::ProtocolVersionReply { accepted }
            | Package::StartReply { accepted }
            | Package::PauseReply { accepted } => out.push(u8::from(*accepted)),
            Package::GetUrControlVersion | Package::Start | Package::Pause => {}
            Package::UrControlVersion {
                major,
                minor,
                bugfix,
                build,
            } => {
                for v in [major, minor, bugfix, build] {
                    out.extend_from_slice(&v.to_be_bytes());
                }
            }
            Package::TextMessage {
                message,
                source,
                level,
            } => {
                // The v2 layout: u8-prefixed strings. (Only a v1 controller uses the other.)
                for s in [message, source] {
                    let b = s.as_bytes();
                    let n = u8::try_from(b.len()).map_err(|_| CodecError::TooLarge(b.len()))?;
                    out.push(n);
                    out.extend_from_slice(b);
                }
                out.push(level.byte());
            }
            Package::Data { recipe_id, payload } => {
                if let Some(id) = recipe_id {
                    out.push(*id);
                }
                out.extend_from_slice(payload);
            }
            Package::SetupOutputs {
                frequency_hz,
                names,
            } => {
                if v2 {
                    out.extend_from_slice(&frequency_hz.unwrap_or(125.0).to_be_bytes());
                }
                out.extend_from_slice(names.join(",").as_bytes());
            }
            Package::SetupOutputsReply { recipe_id, types } => {
                if v2 {
                    out.push(recipe_id.unwrap_or(1));
                }
                out.extend_from_slice(types.join(",").as_bytes());
            }
            Package::SetupInputs { names } => out.extend_from_slice(names.join(",").as_bytes()),
            Package::SetupInputsReply { recipe_id, types } => {
                out.push(*recipe_id);
                out.extend_from_slice(types.join(",").as_bytes());
            }
        }
        let len = u16::try_from(out.len()).map_err(|_| CodecError::TooLarge(out.len()))?;
        out[..2].copy_from_slice(&len.to_be_bytes());
        Ok(out)
    }
}

fn ascii_lossy(b: &[u8]) -> String {
    b.iter()
        .map(|&c| if c.is_ascii() { char::from(c) } else { '?' })
        .collect()
}

/// Refuses a frame shorter than a header, or whose header gives another length.
fn check_header(frame: &[u8]) -> Result<(), CodecError> {
    if frame.len() < HEADER_LEN {
        return Err(CodecError::Truncated {
            what: "header",
            need: HEADER_LEN,
            have: frame.len(),
        });
    }
    let declared = u16::from_be_bytes([frame[0], frame[1]]);
    if usize::from(declared) != frame.len() {
        return Err(CodecError::Recipe(format!(
            "the header says {declared} bytes, the frame has {}",
            frame.len()
        )));
    }
    Ok(())
}

/// A text message's payload: `full` (protocol 2, or from a client) has the message and its
/// source, each behind its length, then the level; protocol 1 from the controller has the level
/// and the message to the end.
fn text_message(mut p: &[u8], full: bool) -> Result<Package, CodecError> {
    let what = "text message";
    if !full {
        let level = MessageLevel::from_byte(take_u8(&mut p, what)?);
        return Ok(Package::TextMessage {
            message: ascii_lossy(p),
            source: String::new(),
            level,
        });
    }
    let n = take_u8(&mut p, what)?;
    let message = ascii_lossy(take(&mut p, usize::from(n), what)?);
    let n = take_u8(&mut p, what)?;
    let source = ascii_lossy(take(&mut p, usize::from(n), what)?);
    let level = MessageLevel::from_byte(take_u8(&mut p, what)?);
    empty(p, what)?;
    Ok(Package::TextMessage {
        message,
        source,
        level,
    })
}

/// A big-endian `f64` off the front of `p`.
fn take_f64(p: &mut &[u8], what: &'static str) -> Result<f64, CodecError> {
    let b = take(p, 8, what)?;
    let mut a = [0u8; 8];
    a.copy_from_slice(b);
    Ok(f64::from_be_bytes(a))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|h| u8::from_str_radix(h, 16).unwrap())
            .collect()
    }

    fn one(frame: &[u8], sender: Sender, version: u16) -> Package {
        assert_eq!(frame_len(frame).unwrap(), Some(frame.len()));
        let p = Package::decode(frame, sender, version).unwrap();
        assert_eq!(p.encode(version).unwrap(), frame, "re-encoding {p:?}");
        p
    }

    // Golden bytes: protocols.md 1.6, ur_rtde 1.6.5 against a stub, captured on the wire.
    #[test]
    fn version_handshake_matches_the_ur_rtde_capture() {
        assert_eq!(
            one(&hex("00 05 56 00 02"), Sender::Client, 2),
            Package::RequestProtocolVersion { version: 2 }
        );
        assert_eq!(
            one(&hex("00 04 56 01"), Sender::Controller, 2),
            Package::ProtocolVersionReply { accepted: true }
        );
        assert_eq!(
            one(&hex("00 03 76"), Sender::Client, 2),
            Package::GetUrControlVersion
        );
        let reply = hex("00 13 76 00 00 00 05 00 00 00 0b 00 00 00 01 00 01 a7 1e");
        assert_eq!(
            one(&reply, Sender::Controller, 2),
            Package::UrControlVersion {
                major: 5,
                minor: 11,
                bugfix: 1,
                build: 108318
            }
        );
        assert_eq!(one(&hex("00 03 53"), Sender::Client, 2), Package::Start);
        assert_eq!(
            one(&hex("00 04 53 01"), Sender::Controller, 2),
            Package::StartReply { accepted: true }
        );
    }

    #[test]
    fn setup_outputs_carries_the_frequency_in_v2_and_drops_the_trailing_comma() {
        let mut frame = hex("00 00 4f 40 7f 40 00 00 00 00 00");
        frame.extend_from_slice(b"timestamp,actual_TCP_pose,");
        let n = frame.len() as u16;
        frame[..2].copy_from_slice(&n.to_be_bytes());
        let p = Package::decode(&frame, Sender::Client, 2).unwrap();
        assert_eq!(
            p,
            Package::SetupOutputs {
                frequency_hz: Some(500.0),
                names: vec!["timestamp".into(), "actual_TCP_pose".into()]
            }
        );
        // v1: names only.
        let mut v1 = vec![0, 0, b'O'];
        v1.extend_from_slice(b"timestamp");
        v1[1] = v1.len() as u8;
        assert_eq!(
            one(&v1, Sender::Client, 1),
            Package::SetupOutputs {
                frequency_hz: None,
                names: vec!["timestamp".into()]
            }
        );
    }

    #[test]
    fn input_data_packages_match_the_movel_and_clear_captures() {
        assert_eq!(
            one(&hex("00 08 55 04 00 00 00 00"), Sender::Client, 2),
            Package::Data {
                recipe_id: Some(4),
                payload: vec![0; 4]
            }
        );
        // moveL: recipe 1 = i0 d0..d7 i1; cmd 3, 8 doubles, async 0. 0x4c = 76 bytes.
        let mut frame = hex("00 4c 55 01 00 00 00 03");
        for d in [0.1, -0.2, 0.3, 3.0, 0.0, 0.0, 0.25, 1.2f64] {
            frame.extend_from_slice(&d.to_be_bytes());
        }
        frame.extend_from_slice(&[0, 0, 0, 0]);
        assert_eq!(frame.len(), 0x4c);
        let p = one(&frame, Sender::Client, 2);
        let Package::Data { recipe_id, payload } = p else {
            panic!("not data")
        };
        assert_eq!(recipe_id, Some(1));
        assert_eq!(payload.len(), 4 + 64 + 4);
    }

    #[test]
    fn v1_outputs_have_no_recipe_id_but_v1_inputs_do() {
        let frame = hex("00 07 55 00 00 00 01");
        assert_eq!(
            Package::decode(&frame, Sender::Controller, 1).unwrap(),
            Package::Data {
                recipe_id: None,
                payload: vec![0, 0, 0, 1]
            }
        );
        assert_eq!(
            Package::decode(&frame, Sender::Client, 1).unwrap(),
            Package::Data {
                recipe_id: Some(0),
                payload: vec![0, 0, 1]
            }
        );
    }

    #[test]
    fn text_messages_in_both_layouts() {
        let mut v2 = vec![0, 0, b'M', 2];
        v2.extend_from_slice(b"hi");
        v2.push(3);
        v2.extend_from_slice(b"src");
        v2.push(2);
        v2[1] = v2.len() as u8;
        assert_eq!(
            one(&v2, Sender::Controller, 2),
            Package::TextMessage {
                message: "hi".into(),
                source: "src".into(),
                level: MessageLevel::Warning
            }
        );
        let v1 = [0, 7, b'M', 1, b'o', b'o', b'p'];
        assert_eq!(
            Package::decode(&v1, Sender::Controller, 1).unwrap(),
            Package::TextMessage {
                message: "oop".into(),
                source: String::new(),
                level: MessageLevel::Error
            }
        );
    }

    #[test]
    fn in_use_and_not_found_replies_decode() {
        let mut f = vec![0, 0, b'I', 0];
        f.extend_from_slice(b"IN_USE,INT32,NOT_FOUND");
        f[1] = f.len() as u8;
        assert_eq!(
            one(&f, Sender::Controller, 2),
            Package::SetupInputsReply {
                recipe_id: 0,
                types: vec!["IN_USE".into(), "INT32".into(), "NOT_FOUND".into()]
            }
        );
    }

    #[test]
    fn framing_waits_for_whole_packages_and_rejects_bad_sizes() {
        assert_eq!(frame_len(&[]).unwrap(), None);
        assert_eq!(frame_len(&[0, 5]).unwrap(), None);
        assert_eq!(frame_len(&[0, 5, b'V', 0]).unwrap(), None);
        assert_eq!(frame_len(&[0, 5, b'V', 0, 2, 9]).unwrap(), Some(5));
        assert_eq!(
            frame_len(&[0, 2, b'V']).unwrap_err(),
            CodecError::BadSize { declared: 2 }
        );
        assert!(matches!(
            Package::decode(&[0, 4, b'V', 1], Sender::Client, 2),
            Err(CodecError::Truncated { .. })
        ));
        assert!(matches!(
            Package::decode(&[0, 5, b'S', 1, 1], Sender::Controller, 2),
            Err(CodecError::Trailing { .. })
        ));
        assert_eq!(
            Package::decode(&[0, 3, b'Z'], Sender::Client, 2).unwrap_err(),
            CodecError::UnknownType(b'Z')
        );
    }
}
