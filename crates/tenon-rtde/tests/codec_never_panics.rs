//! The RTDE decoder takes arbitrary bytes from the network: it must answer every input with a
//! package, "incomplete" or an error, never a panic; and what it encodes it decodes back.

use proptest::prelude::*;
use tenon_rtde::package::{Package, Sender, frame_len};
use tenon_rtde::recipe::Recipe;
use tenon_rtde::types::{Direction, RtdeType, Value, field_type};

fn decode_stream(bytes: &[u8], sender: Sender, version: u16) {
    let mut buf = bytes;
    while let Ok(Some(n)) = frame_len(buf) {
        let _ = Package::decode(&buf[..n], sender, version);
        buf = &buf[n..];
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        for sender in [Sender::Client, Sender::Controller] {
            for version in [1, 2] {
                decode_stream(&bytes, sender, version);
            }
        }
    }

    #[test]
    fn a_valid_header_with_random_payload_never_panics(
        kind in prop::sample::select(b"VvMUOISPZ".to_vec()),
        payload in proptest::collection::vec(any::<u8>(), 0..300),
    ) {
        let mut frame = vec![0, 0, kind];
        frame.extend_from_slice(&payload);
        let n = frame.len() as u16;
        frame[..2].copy_from_slice(&n.to_be_bytes());
        for sender in [Sender::Client, Sender::Controller] {
            for version in [1, 2] {
                let _ = Package::decode(&frame, sender, version);
            }
        }
    }

    #[test]
    fn recipe_decode_never_panics(payload in proptest::collection::vec(any::<u8>(), 0..200)) {
        let names: Vec<String> = ["timestamp", "actual_TCP_pose", "robot_mode", "payload_cog"]
            .iter().map(|s| s.to_string()).collect();
        let types: Vec<String> = names
            .iter()
            .map(|n| field_type(n, Direction::Output).unwrap().name().to_string())
            .collect();
        let r = Recipe::from_reply(1, &names, &types).unwrap();
        let _ = r.decode(&payload);
    }

    #[test]
    fn data_values_round_trip(t in any::<f64>(), q in proptest::array::uniform6(any::<f64>()),
                              mode in any::<i32>()) {
        let names: Vec<String> = ["timestamp", "actual_q", "robot_mode"]
            .iter().map(|s| s.to_string()).collect();
        let types: Vec<String> = [RtdeType::Double, RtdeType::Vector6d, RtdeType::Int32]
            .iter().map(|t| t.name().to_string()).collect();
        let r = Recipe::from_reply(1, &names, &types).unwrap();
        let v = vec![Value::Double(t), Value::Vector6d(q), Value::Int32(mode)];
        let bytes = r.encode(&v).unwrap();
        let back = r.decode(&bytes).unwrap();
        // Compare bits: NaN payloads must survive too.
        let bits = |v: &[Value]| format!("{:?}", v.iter().map(|x| match x {
            Value::Double(d) => vec![d.to_bits()],
            Value::Vector6d(a) => a.iter().map(|d| d.to_bits()).collect(),
            Value::Int32(i) => vec![*i as u64],
            _ => vec![],
        }).collect::<Vec<_>>());
        prop_assert_eq!(bits(&back), bits(&v));
    }
}
