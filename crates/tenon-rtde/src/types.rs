//! RTDE data types and the controller's field table (docs/research/protocols.md sections 1.3 and 1.5).
//!
//! One table serves the client and the emulator. It matters to be exact: ur_rtde decodes the
//! output packages with its own name-to-type table, not with the types the controller returns,
//! so a field whose type differs here would be misread by it.

use crate::error::CodecError;

/// A field's wire type. All values are big-endian.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RtdeType {
    /// 1 byte, 0 false, else true.
    Bool,
    /// 1 byte.
    Uint8,
    /// 4 bytes.
    Uint32,
    /// 8 bytes.
    Uint64,
    /// 4 bytes, two's complement.
    Int32,
    /// 8 bytes, IEEE 754.
    Double,
    /// 3 doubles.
    Vector3d,
    /// 6 doubles.
    Vector6d,
    /// 6 int32.
    Vector6Int32,
    /// 6 uint32.
    Vector6Uint32,
}

impl RtdeType {
    /// The type's name as the setup replies spell it.
    pub fn name(self) -> &'static str {
        match self {
            RtdeType::Bool => "BOOL",
            RtdeType::Uint8 => "UINT8",
            RtdeType::Uint32 => "UINT32",
            RtdeType::Uint64 => "UINT64",
            RtdeType::Int32 => "INT32",
            RtdeType::Double => "DOUBLE",
            RtdeType::Vector3d => "VECTOR3D",
            RtdeType::Vector6d => "VECTOR6D",
            RtdeType::Vector6Int32 => "VECTOR6INT32",
            RtdeType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// The type named `name` in a setup reply; `None` for anything else (`NOT_FOUND`,
    /// `IN_USE` included).
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "BOOL" => RtdeType::Bool,
            "UINT8" => RtdeType::Uint8,
            "UINT32" => RtdeType::Uint32,
            "UINT64" => RtdeType::Uint64,
            "INT32" => RtdeType::Int32,
            "DOUBLE" => RtdeType::Double,
            "VECTOR3D" => RtdeType::Vector3d,
            "VECTOR6D" => RtdeType::Vector6d,
            "VECTOR6INT32" => RtdeType::Vector6Int32,
            "VECTOR6UINT32" => RtdeType::Vector6Uint32,
            _ => return None,
        })
    }

    /// Bytes on the wire.
    pub fn size(self) -> usize {
        match self {
            RtdeType::Bool | RtdeType::Uint8 => 1,
            RtdeType::Uint32 | RtdeType::Int32 => 4,
            RtdeType::Uint64 | RtdeType::Double => 8,
            RtdeType::Vector3d | RtdeType::Vector6Int32 | RtdeType::Vector6Uint32 => 24,
            RtdeType::Vector6d => 48,
        }
    }

    /// The zero value of this type.
    pub fn zero(self) -> Value {
        match self {
            RtdeType::Bool => Value::Bool(false),
            RtdeType::Uint8 => Value::Uint8(0),
            RtdeType::Uint32 => Value::Uint32(0),
            RtdeType::Uint64 => Value::Uint64(0),
            RtdeType::Int32 => Value::Int32(0),
            RtdeType::Double => Value::Double(0.0),
            RtdeType::Vector3d => Value::Vector3d([0.0; 3]),
            RtdeType::Vector6d => Value::Vector6d([0.0; 6]),
            RtdeType::Vector6Int32 => Value::Vector6Int32([0; 6]),
            RtdeType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }
}

/// A field's value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// BOOL.
    Bool(bool),
    /// UINT8.
    Uint8(u8),
    /// UINT32.
    Uint32(u32),
    /// UINT64.
    Uint64(u64),
    /// INT32.
    Int32(i32),
    /// DOUBLE.
    Double(f64),
    /// VECTOR3D.
    Vector3d([f64; 3]),
    /// VECTOR6D.
    Vector6d([f64; 6]),
    /// VECTOR6INT32.
    Vector6Int32([i32; 6]),
    /// VECTOR6UINT32.
    Vector6Uint32([u32; 6]),
}

impl Value {
    /// The value's type.
    pub fn rtde_type(&self) -> RtdeType {
        match self {
            Value::Bool(_) => RtdeType::Bool,
            Value::Uint8(_) => RtdeType::Uint8,
            Value::Uint32(_) => RtdeType::Uint32,
            Value::Uint64(_) => RtdeType::Uint64,
            Value::Int32(_) => RtdeType::Int32,
            Value::Double(_) => RtdeType::Double,
            Value::Vector3d(_) => RtdeType::Vector3d,
            Value::Vector6d(_) => RtdeType::Vector6d,
            Value::Vector6Int32(_) => RtdeType::Vector6Int32,
            Value::Vector6Uint32(_) => RtdeType::Vector6Uint32,
        }
    }

    /// Appends the big-endian encoding.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match *self {
            Value::Bool(b) => out.push(u8::from(b)),
            Value::Uint8(v) => out.push(v),
            Value::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Vector3d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Int32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Uint32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }

    /// Decodes one value of type `ty` from the front of `bytes`; returns it and the rest.
    pub fn decode(ty: RtdeType, bytes: &[u8]) -> Result<(Value, &[u8]), CodecError> {
        if bytes.len() < ty.size() {
            return Err(CodecError::Truncated {
                what: ty.name(),
                need: ty.size(),
                have: bytes.len(),
            });
        }
        let (b, rest) = bytes.split_at(ty.size());
        let u32_at = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let u64_at = |i: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[i..i + 8]);
            u64::from_be_bytes(a)
        };
        let f64_at = |i: usize| f64::from_bits(u64_at(i));
        let v = match ty {
            RtdeType::Bool => Value::Bool(b[0] != 0),
            RtdeType::Uint8 => Value::Uint8(b[0]),
            RtdeType::Uint32 => Value::Uint32(u32_at(0)),
            RtdeType::Uint64 => Value::Uint64(u64_at(0)),
            RtdeType::Int32 => Value::Int32(u32_at(0) as i32),
            RtdeType::Double => Value::Double(f64_at(0)),
            RtdeType::Vector3d => Value::Vector3d(std::array::from_fn(|k| f64_at(8 * k))),
            RtdeType::Vector6d => Value::Vector6d(std::array::from_fn(|k| f64_at(8 * k))),
            RtdeType::Vector6Int32 => {
                Value::Vector6Int32(std::array::from_fn(|k| u32_at(4 * k) as i32))
            }
            RtdeType::Vector6Uint32 => Value::Vector6Uint32(std::array::from_fn(|k| u32_at(4 * k))),
        };
        Ok((v, rest))
    }

    /// As a double, for the numeric scalar types.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Double(v) => Some(v),
            Value::Int32(v) => Some(f64::from(v)),
            Value::Uint32(v) => Some(f64::from(v)),
            Value::Uint8(v) => Some(f64::from(v)),
            _ => None,
        }
    }
}

/// Which way a field flows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Controller to client (`CONTROL_PACKAGE_SETUP_OUTPUTS`).
    Output,
    /// Client to controller (`CONTROL_PACKAGE_SETUP_INPUTS`).
    Input,
}

/// Output fields with fixed names (docs/research/protocols.md 1.5, the official table).
const OUTPUT_FIELDS: &[(&str, RtdeType)] = {
    use RtdeType::*;
    &[
        ("timestamp", Double),
        ("target_q", Vector6d),
        ("target_qd", Vector6d),
        ("target_qdd", Vector6d),
        ("target_current", Vector6d),
        ("target_moment", Vector6d),
        ("actual_q", Vector6d),
        ("actual_qd", Vector6d),
        ("actual_current", Vector6d),
        ("joint_control_output", Vector6d),
        ("actual_TCP_pose", Vector6d),
        ("actual_TCP_speed", Vector6d),
        ("actual_TCP_force", Vector6d),
        ("target_TCP_pose", Vector6d),
        ("target_TCP_speed", Vector6d),
        ("actual_digital_input_bits", Uint64),
        ("joint_temperatures", Vector6d),
        ("actual_execution_time", Double),
        ("robot_mode", Int32),
        ("joint_mode", Vector6Int32),
        ("safety_mode", Int32),
        ("safety_status", Int32),
        ("actual_tool_accelerometer", Vector3d),
        ("speed_scaling", Double),
        ("target_speed_fraction", Double),
        ("actual_momentum", Double),
        ("actual_main_voltage", Double),
        ("actual_robot_voltage", Double),
        ("actual_robot_current", Double),
        ("actual_joint_voltage", Vector6d),
        ("actual_digital_output_bits", Uint64),
        ("runtime_state", Uint32),
        ("elbow_position", Vector3d),
        ("elbow_velocity", Vector3d),
        ("robot_status_bits", Uint32),
        ("safety_status_bits", Uint32),
        ("analog_io_types", Uint32),
        ("standard_analog_input0", Double),
        ("standard_analog_input1", Double),
        ("standard_analog_output0", Double),
        ("standard_analog_output1", Double),
        ("io_current", Double),
        ("tool_mode", Uint32),
        ("tool_output_voltage", Int32),
        ("tcp_force_scalar", Double),
        ("output_bit_registers0_to_31", Uint32),
        ("output_bit_registers32_to_63", Uint32),
        ("script_control_line", Uint32),
        ("tcp_offset", Vector6d),
        ("ft_raw_wrench", Vector6d),
        ("payload", Double),
        ("payload_cog", Vector3d),
        ("payload_inertia", Vector6d),
        // Input fields are readable as outputs too.
        ("input_bit_registers0_to_31", Uint32),
        ("input_bit_registers32_to_63", Uint32),
    ]
};

/// Input fields with fixed names.
const INPUT_FIELDS: &[(&str, RtdeType)] = {
    use RtdeType::*;
    &[
        ("input_bit_registers0_to_31", Uint32),
        ("input_bit_registers32_to_63", Uint32),
        ("speed_slider_mask", Uint32),
        ("speed_slider_fraction", Double),
        ("standard_digital_output_mask", Uint8),
        ("standard_digital_output", Uint8),
        ("configurable_digital_output_mask", Uint8),
        ("configurable_digital_output", Uint8),
        ("standard_analog_output_mask", Uint8),
        ("standard_analog_output_type", Uint8),
        ("standard_analog_output_0", Double),
        ("standard_analog_output_1", Double),
        ("external_force_torque", Vector6d),
    ]
};

/// `prefix` followed by a decimal number in `range` (no sign, no leading zeros but "0").
fn register_index(name: &str, prefix: &str, range: std::ops::RangeInclusive<u32>) -> Option<u32> {
    let digits = name.strip_prefix(prefix)?;
    if digits.is_empty()
        || digits.len() > 3
        || !digits.bytes().all(|b| b.is_ascii_digit())
        || (digits.len() > 1 && digits.starts_with('0'))
    {
        return None;
    }
    let n: u32 = digits.parse().ok()?;
    range.contains(&n).then_some(n)
}

/// The register fields: `(prefix, index range, type)`.
const INPUT_REGISTERS: &[(&str, std::ops::RangeInclusive<u32>, RtdeType)] = &[
    ("input_int_register_", 0..=47, RtdeType::Int32),
    ("input_double_register_", 0..=47, RtdeType::Double),
    ("input_bit_register_", 64..=127, RtdeType::Bool),
];
const OUTPUT_REGISTERS: &[(&str, std::ops::RangeInclusive<u32>, RtdeType)] = &[
    ("output_int_register_", 0..=47, RtdeType::Int32),
    ("output_double_register_", 0..=47, RtdeType::Double),
    ("output_bit_register_", 64..=127, RtdeType::Bool),
];

/// The type of field `name` in `direction`, or `None` when the controller does not know it
/// (its setup reply then says `NOT_FOUND`).
pub fn field_type(name: &str, direction: Direction) -> Option<RtdeType> {
    let (fixed, registers): (&[(&str, RtdeType)], _) = match direction {
        Direction::Output => (OUTPUT_FIELDS, OUTPUT_REGISTERS),
        Direction::Input => (INPUT_FIELDS, INPUT_REGISTERS),
    };
    if let Some((_, t)) = fixed.iter().find(|(n, _)| *n == name) {
        return Some(*t);
    }
    let regs = registers.iter().chain(if direction == Direction::Output {
        // Inputs are readable as outputs.
        INPUT_REGISTERS.iter()
    } else {
        [].iter()
    });
    for (prefix, range, ty) in regs {
        if register_index(name, prefix, range.clone()).is_some() {
            return Some(*ty);
        }
    }
    if direction == Direction::Output {
        return INPUT_FIELDS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| *t);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_d_vectors_are_exactly_the_four_the_official_table_names() {
        let three: Vec<&str> = OUTPUT_FIELDS
            .iter()
            .filter(|(_, t)| *t == RtdeType::Vector3d)
            .map(|(n, _)| *n)
            .collect();
        assert_eq!(
            three,
            [
                "actual_tool_accelerometer",
                "elbow_position",
                "elbow_velocity",
                "payload_cog"
            ]
        );
    }

    #[test]
    fn register_names_parse_in_range_only() {
        use Direction::*;
        assert_eq!(
            field_type("output_int_register_47", Output),
            Some(RtdeType::Int32)
        );
        assert_eq!(field_type("output_int_register_48", Output), None);
        assert_eq!(field_type("output_int_register_07", Output), None);
        assert_eq!(field_type("output_int_register_", Output), None);
        assert_eq!(field_type("output_int_register_-1", Output), None);
        assert_eq!(
            field_type("output_bit_register_64", Output),
            Some(RtdeType::Bool)
        );
        assert_eq!(field_type("output_bit_register_63", Output), None);
        assert_eq!(
            field_type("input_double_register_24", Input),
            Some(RtdeType::Double)
        );
        // Inputs read back as outputs; outputs are not inputs.
        assert_eq!(
            field_type("input_double_register_24", Output),
            Some(RtdeType::Double)
        );
        assert_eq!(field_type("output_int_register_0", Input), None);
        assert_eq!(field_type("actual_TCP_pose", Input), None);
        assert_eq!(
            field_type("external_force_torque", Input),
            Some(RtdeType::Vector6d)
        );
    }

    #[test]
    fn values_round_trip_big_endian() {
        let v = Value::Vector6Int32([1, -2, 3, -4, 5, i32::MIN]);
        let mut b = Vec::new();
        v.encode(&mut b);
        assert_eq!(&b[..8], &[0, 0, 0, 1, 0xff, 0xff, 0xff, 0xfe]);
        let (back, rest) = Value::decode(RtdeType::Vector6Int32, &b).unwrap();
        assert_eq!(back, v);
        assert!(rest.is_empty());
        let mut d = Vec::new();
        Value::Double(500.0).encode(&mut d);
        assert_eq!(d, [0x40, 0x7f, 0x40, 0, 0, 0, 0, 0]);
    }
}
