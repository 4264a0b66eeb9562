//! CRC-16/MODBUS: init 0xFFFF, reflected polynomial 0xA001, no final xor; sent low byte first
//! (docs/research/protocols.md 3). Check value: `crc16(b"123456789") == 0x4B37`.

/// The CRC of `bytes`.
pub fn crc16(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in bytes {
        crc ^= u16::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xA001
            } else {
                crc >> 1
            };
        }
    }
    crc
}

/// `bytes` followed by their CRC, low byte first.
pub fn with_crc(bytes: &[u8]) -> Vec<u8> {
    let mut v = bytes.to_vec();
    v.extend_from_slice(&crc16(bytes).to_le_bytes());
    v
}

/// Whether the last two bytes of `frame` are the CRC of the rest.
pub fn crc_ok(frame: &[u8]) -> bool {
    match frame.len().checked_sub(2) {
        Some(n) if n > 0 => crc16(&frame[..n]).to_le_bytes() == [frame[n], frame[n + 1]],
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_value_and_the_manuals_frames() {
        assert_eq!(crc16(b"123456789"), 0x4B37);
        // FC03 read of 6 registers from 180 (docs/research/protocols.md 3; the manual's table has a typo).
        assert_eq!(
            with_crc(&[0x09, 0x03, 0x00, 0xB4, 0x00, 0x06]),
            [0x09, 0x03, 0x00, 0xB4, 0x00, 0x06, 0x84, 0xA6]
        );
        // FC16 start stream, and its echo.
        assert_eq!(
            with_crc(&[0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x02, 0x02, 0x00]),
            [
                0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x02, 0x02, 0x00, 0xCD, 0xCA
            ]
        );
        assert!(crc_ok(&[0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x21, 0x52]));
        assert!(!crc_ok(&[0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x21, 0x53]));
        assert!(!crc_ok(&[0x01]));
    }
}
