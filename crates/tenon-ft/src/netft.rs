//! ATI Net F/T: the UDP RDT protocol and the calibration from `/netftapi2.xml`
//! (docs/research/protocols.md 4).
//!
//! ```text
//! request (UDP to port 49152, 8 bytes BE):  u16 0x1234, u16 command, u32 sample_count
//!   commands: 0x0000 stop, 0x0002 start real-time, 0x0003 start buffered, 0x0042 bias
//! record (36 bytes BE): u32 rdt_sequence, u32 ft_sequence, u32 status, i32 Fx Fy Fz Tx Ty Tz
//!   F = counts / cpf, T = counts / cpt, in the units the XML names
//! ```
//!
//! The box answers from port 49152 to the address that sent the command.

use crate::error::FtError;

/// The RDT port.
pub const RDT_PORT: u16 = 49152;
/// The request header.
pub const HEADER: u16 = 0x1234;
/// Bytes of a record.
pub const RECORD_LEN: usize = 36;

/// RDT commands.
pub mod command {
    /// Stop streaming.
    pub const STOP: u16 = 0x0000;
    /// Start real-time streaming: one record per datagram.
    pub const START_REAL_TIME: u16 = 0x0002;
    /// Start buffered streaming: several records per datagram.
    pub const START_BUFFERED: u16 = 0x0003;
    /// Set the software bias (the box's own tare).
    pub const BIAS: u16 = 0x0042;
}

/// A request datagram.
pub fn request(command: u16, sample_count: u32) -> [u8; 8] {
    let mut b = [0u8; 8];
    b[..2].copy_from_slice(&HEADER.to_be_bytes());
    b[2..4].copy_from_slice(&command.to_be_bytes());
    b[4..].copy_from_slice(&sample_count.to_be_bytes());
    b
}

/// Parses a request datagram: `(command, sample_count)`.
pub fn parse_request(b: &[u8]) -> Result<(u16, u32), FtError> {
    if b.len() != 8 {
        return Err(FtError::Frame(format!(
            "RDT request of {} bytes, expected 8",
            b.len()
        )));
    }
    let header = u16::from_be_bytes([b[0], b[1]]);
    if header != HEADER {
        return Err(FtError::Frame(format!("RDT request header {header:#06x}")));
    }
    Ok((
        u16::from_be_bytes([b[2], b[3]]),
        u32::from_be_bytes([b[4], b[5], b[6], b[7]]),
    ))
}

/// One RDT record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Record {
    /// Counts every record sent.
    pub rdt_sequence: u32,
    /// Counts every internal sample.
    pub ft_sequence: u32,
    /// 0 when healthy; an error code otherwise.
    pub status: u32,
    /// `Fx Fy Fz Tx Ty Tz` in counts.
    pub counts: [i32; 6],
}

impl Record {
    /// The record's bytes.
    pub fn encode(&self) -> [u8; RECORD_LEN] {
        let mut b = [0u8; RECORD_LEN];
        b[..4].copy_from_slice(&self.rdt_sequence.to_be_bytes());
        b[4..8].copy_from_slice(&self.ft_sequence.to_be_bytes());
        b[8..12].copy_from_slice(&self.status.to_be_bytes());
        for (k, c) in self.counts.iter().enumerate() {
            b[12 + 4 * k..16 + 4 * k].copy_from_slice(&c.to_be_bytes());
        }
        b
    }

    /// Parses one record.
    pub fn decode(b: &[u8]) -> Result<Record, FtError> {
        if b.len() != RECORD_LEN {
            return Err(FtError::Frame(format!(
                "RDT record of {} bytes, expected {RECORD_LEN}",
                b.len()
            )));
        }
        let u = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        Ok(Record {
            rdt_sequence: u(0),
            ft_sequence: u(4),
            status: u(8),
            counts: std::array::from_fn(|k| u(12 + 4 * k) as i32),
        })
    }
}

/// The calibration the box reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Counts per force unit.
    pub counts_per_force: f64,
    /// Counts per torque unit.
    pub counts_per_torque: f64,
    /// Newtons per force unit.
    pub newton_per_unit: f64,
    /// Newton metres per torque unit.
    pub newton_metre_per_unit: f64,
    /// The force unit as the box names it.
    pub force_unit: String,
    /// The torque unit as the box names it.
    pub torque_unit: String,
    /// The RDT output rate, Hz.
    pub rdt_rate_hz: f64,
}

fn tag<'a>(xml: &'a str, name: &str) -> Option<&'a str> {
    let open = format!("<{name}>");
    let close = format!("</{name}>");
    let start = xml.find(&open)? + open.len();
    let end = xml[start..].find(&close)? + start;
    Some(xml[start..end].trim())
}

fn number(xml: &str, name: &str) -> Result<f64, FtError> {
    let text = tag(xml, name)
        .ok_or_else(|| FtError::Config(format!("the Net F/T configuration has no <{name}>")))?;
    let v: f64 = text
        .parse()
        .map_err(|_| FtError::Config(format!("<{name}> is {text:?}, not a number")))?;
    tenon_core::check::Limit::above(0.0, f64::MAX, "", "a calibration factor or rate")
        .check(&format!("<{name}>"), v)
        .map_err(|e| FtError::Config(format!("the Net F/T configuration: {e}")))
}

/// Newtons per unit of a force unit name.
fn force_unit(name: &str) -> Result<f64, FtError> {
    Ok(match name {
        "N" => 1.0,
        "kN" => 1000.0,
        "lbf" => 4.448_221_615_260_5,
        "klbf" => 4_448.221_615_260_5,
        "kgf" => 9.806_65,
        "gf" => 0.009_806_65,
        other => {
            return Err(FtError::Config(format!(
                "unknown Net F/T force unit {other:?}"
            )));
        }
    })
}

/// Newton metres per unit of a torque unit name.
fn torque_unit(name: &str) -> Result<f64, FtError> {
    let lbf = 4.448_221_615_260_5;
    Ok(match name {
        "Nm" | "N-m" => 1.0,
        "Nmm" | "N-mm" => 1e-3,
        "kNm" | "kN-m" => 1000.0,
        "lbf-in" | "lbfin" => lbf * 0.0254,
        "lbf-ft" | "lbfft" => lbf * 0.3048,
        "kgf-cm" | "kgfcm" => 9.806_65 * 0.01,
        other => {
            return Err(FtError::Config(format!(
                "unknown Net F/T torque unit {other:?}"
            )));
        }
    })
}

impl Calibration {
    /// From the text of `/netftapi2.xml`.
    pub fn from_xml(xml: &str) -> Result<Self, FtError> {
        let fu = tag(xml, "scfgfu").unwrap_or("N").to_string();
        let tu = tag(xml, "scfgtu").unwrap_or("Nm").to_string();
        Ok(Self {
            counts_per_force: number(xml, "cfgcpf")?,
            counts_per_torque: number(xml, "cfgcpt")?,
            newton_per_unit: force_unit(&fu)?,
            newton_metre_per_unit: torque_unit(&tu)?,
            force_unit: fu,
            torque_unit: tu,
            rdt_rate_hz: number(xml, "comrdtrate").unwrap_or(1000.0),
        })
    }

    /// The SI wrench of a record's counts.
    pub fn wrench(&self, counts: [i32; 6]) -> [f64; 6] {
        std::array::from_fn(|k| {
            let c = f64::from(counts[k]);
            if k < 3 {
                c / self.counts_per_force * self.newton_per_unit
            } else {
                c / self.counts_per_torque * self.newton_metre_per_unit
            }
        })
    }

    /// The counts of an SI wrench (saturating).
    pub fn counts(&self, w: [f64; 6]) -> [i32; 6] {
        std::array::from_fn(|k| {
            let c = if k < 3 {
                w[k] / self.newton_per_unit * self.counts_per_force
            } else {
                w[k] / self.newton_metre_per_unit * self.counts_per_torque
            };
            c.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
        })
    }

    /// The configuration document an emulated box serves.
    pub fn to_xml(&self) -> String {
        format!(
            "<?xml version=\"1.0\" encoding=\"utf-8\"?>\n<netft>\n<setcfgsel>0</setcfgsel>\n\
             <cfgcpf>{}</cfgcpf>\n<cfgcpt>{}</cfgcpt>\n<scfgfu>{}</scfgfu>\n<scfgtu>{}</scfgtu>\n\
             <comrdtrate>{}</comrdtrate>\n</netft>\n",
            self.counts_per_force,
            self.counts_per_torque,
            self.force_unit,
            self.torque_unit,
            self.rdt_rate_hz
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_and_records_match_the_protocol() {
        assert_eq!(
            request(command::START_REAL_TIME, 0),
            [0x12, 0x34, 0x00, 0x02, 0, 0, 0, 0]
        );
        assert_eq!(
            request(command::BIAS, 0),
            [0x12, 0x34, 0x00, 0x42, 0, 0, 0, 0]
        );
        assert_eq!(parse_request(&request(3, 7)).unwrap(), (3, 7));
        assert!(parse_request(&[0x12, 0x35, 0, 2, 0, 0, 0, 0]).is_err());
        let r = Record {
            rdt_sequence: 1,
            ft_sequence: 2,
            status: 0,
            counts: [1_000_000, -2, 3, -4, 5, i32::MIN],
        };
        let b = r.encode();
        assert_eq!(&b[..4], &[0, 0, 0, 1]);
        assert_eq!(&b[12..16], &1_000_000i32.to_be_bytes());
        assert_eq!(Record::decode(&b).unwrap(), r);
        assert!(Record::decode(&b[..35]).is_err());
    }

    #[test]
    fn calibration_scales_counts_in_the_boxs_units() {
        let xml = "<netft><cfgcpf>1000000</cfgcpf><cfgcpt>1000</cfgcpt>\
                   <scfgfu>lbf</scfgfu><scfgtu>lbf-in</scfgtu><comrdtrate>500</comrdtrate></netft>";
        let c = Calibration::from_xml(xml).unwrap();
        let w = c.wrench([1_000_000, 0, 0, 1000, 0, 0]);
        assert!((w[0] - 4.448_221_615_260_5).abs() < 1e-12);
        assert!((w[3] - 0.112_984_829).abs() < 1e-8);
        assert_eq!(c.rdt_rate_hz, 500.0);
        assert_eq!(c.counts(w), [1_000_000, 0, 0, 1000, 0, 0]);
        let back = Calibration::from_xml(&c.to_xml()).unwrap();
        assert_eq!(back, c);
        assert!(Calibration::from_xml("<netft></netft>").is_err());
        assert!(Calibration::from_xml("<cfgcpf>x</cfgcpf><cfgcpt>1</cfgcpt>").is_err());
        assert!(
            Calibration::from_xml("<cfgcpf>1</cfgcpf><cfgcpt>1</cfgcpt><scfgfu>furlong</scfgfu>")
                .is_err()
        );
    }
}
