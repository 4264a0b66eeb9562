//! Every decoder of outside bytes, fed mutated and random inputs: none may panic.
//!
//! Each decoder starts from valid encodings (golden packages, frames, files and the example
//! configuration files) and is fed, from a seeded RNG, inputs made by flipping bits,
//! truncating, inserting, deleting and overwriting bytes (with 0x00, 0xFF, 0x7F and random
//! runs), splicing two valid inputs, patching length fields, and plain random bytes. A panic
//! anywhere is caught, counted and reported with the input that caused it.
//!
//! CI runs 3 000 inputs per decoder. The table in docs/reliability.md comes from
//! `TENON_FUZZ_INPUTS=1000000 cargo test -p tenon-cli --test fuzz_decoders -- --nocapture`
//! which prints `decoder | inputs tried | panics | refused`.
#![allow(clippy::unwrap_used, missing_docs)]

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use tenon_core::Rng;

/// A decoder call: whether it accepted the input.
type Decode = Box<dyn Fn(&[u8]) -> bool>;

/// One decoder under test: its name, valid seed inputs, and the call.
struct Target {
    name: &'static str,
    seeds: Vec<Vec<u8>>,
    /// Returns whether the input was accepted (for the "refused" column).
    decode: Decode,
}

fn mutate(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let pick = |rng: &mut Rng| seeds[rng.below(seeds.len() as u64) as usize].clone();
    let mut b = pick(rng);
    let rounds = 1 + rng.below(4);
    for _ in 0..rounds {
        let len = b.len() as u64;
        match rng.below(9) {
            0 if len > 0 => {
                let i = rng.below(len) as usize;
                b[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => b.truncate(rng.below(len) as usize),
            2 => {
                let i = rng.below(len + 1) as usize;
                let n = 1 + rng.below(16) as usize;
                for _ in 0..n {
                    b.insert(i.min(b.len()), rng.next_u64() as u8);
                }
            }
            3 if len > 0 => {
                let i = rng.below(len) as usize;
                let n = (1 + rng.below(16) as usize).min(b.len() - i);
                b.drain(i..i + n);
            }
            4 if len > 0 => {
                let i = rng.below(len) as usize;
                let fill = [0x00, 0xFF, 0x7F, 0x80][rng.below(4) as usize];
                let n = (1 + rng.below(8) as usize).min(b.len() - i);
                b[i..i + n].iter_mut().for_each(|x| *x = fill);
            }
            5 => {
                let other = pick(rng);
                let cut = rng.below(b.len() as u64 + 1) as usize;
                let from = rng.below(other.len() as u64 + 1) as usize;
                b.truncate(cut);
                b.extend_from_slice(&other[from..]);
            }
            6 if len >= 4 => {
                // A length or size field set to an extreme.
                let i = rng.below(len - 3) as usize;
                let v = [0u32, 1, 0xFFFF, 0xFFFF_FFFF, 0x7FFF_FFFF][rng.below(5) as usize];
                b[i..i + 4].copy_from_slice(&v.to_le_bytes());
            }
            7 => {
                let n = rng.below(64) as usize;
                b = (0..n).map(|_| rng.next_u64() as u8).collect();
            }
            _ if len > 0 => {
                let i = rng.below(len) as usize;
                b[i] = rng.next_u64() as u8;
            }
            _ => {}
        }
    }
    b
}

/// Runs `n` inputs through `t`; returns (panics, refused, first panicking input).
fn run(t: &Target, n: u64, seed: u64) -> (u64, u64, Option<Vec<u8>>) {
    let mut rng = Rng::derive(seed, t.name);
    let (mut panics, mut refused, mut first) = (0, 0, None);
    for k in 0..n {
        // The seeds themselves first, then mutations.
        let input = match t.seeds.get(k as usize) {
            Some(s) => s.clone(),
            None => mutate(&mut rng, &t.seeds),
        };
        match catch_unwind(AssertUnwindSafe(|| (t.decode)(&input))) {
            Ok(true) => {}
            Ok(false) => refused += 1,
            Err(_) => {
                panics += 1;
                first.get_or_insert(input);
            }
        }
    }
    (panics, refused, first)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn example(name: &str) -> Vec<u8> {
    std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../examples")
            .join(name),
    )
    .unwrap()
}

fn targets() -> Vec<Target> {
    use tenon_rtde::package::{Package, Sender, frame_len};
    let client_pkgs = [
        Package::RequestProtocolVersion { version: 2 },
        Package::GetUrControlVersion,
        Package::SetupOutputs {
            frequency_hz: Some(125.0),
            names: vec!["timestamp".into(), "actual_TCP_pose".into()],
        },
        Package::SetupInputs {
            names: vec![
                "input_int_register_0".into(),
                "input_double_register_0".into(),
            ],
        },
        Package::Start,
        Package::Pause,
        Package::Data {
            recipe_id: Some(1),
            payload: vec![0, 0, 0, 7, 63, 240, 0, 0, 0, 0, 0, 0],
        },
    ];
    let server_pkgs = [
        Package::ProtocolVersionReply { accepted: true },
        Package::UrControlVersion {
            major: 5,
            minor: 11,
            bugfix: 1,
            build: 108_318,
        },
        Package::SetupOutputsReply {
            recipe_id: Some(1),
            types: vec!["DOUBLE".into(), "VECTOR6D".into()],
        },
        Package::SetupInputsReply {
            recipe_id: 1,
            types: vec!["INT32".into(), "IN_USE".into()],
        },
        Package::StartReply { accepted: true },
        Package::Data {
            recipe_id: Some(1),
            payload: vec![0; 56],
        },
    ];
    let enc = |ps: &[Package], v: u16| -> Vec<Vec<u8>> {
        ps.iter().filter_map(|p| p.encode(v).ok()).collect()
    };
    let rtde = |sender: Sender| {
        Box::new(move |b: &[u8]| {
            let framed = frame_len(b).is_ok();
            let v1 = Package::decode(b, sender, 1).is_ok();
            let v2 = Package::decode(b, sender, 2).is_ok();
            framed && (v1 || v2)
        }) as Decode
    };
    let mut client_seeds = enc(&client_pkgs, 2);
    client_seeds.extend(enc(&client_pkgs, 1));
    let mut server_seeds = enc(&server_pkgs, 2);
    server_seeds.extend(enc(&server_pkgs, 1));

    let ft300_frames: Vec<u8> = (0..4)
        .flat_map(|k| tenon_ft::ft300::encode_frame([k, -k, 300, 4, -5, 6]))
        .collect();
    let netft_record = tenon_ft::netft::Record {
        rdt_sequence: 9,
        ft_sequence: 3,
        status: 0,
        counts: [1, -2, 3, -4, 5, -6],
    }
    .encode()
    .to_vec();
    let xml = tenon_ft::NetFtEmulatorConfig::default()
        .calibration
        .to_xml()
        .into_bytes();

    let log_payloads: Vec<Vec<u8>> = {
        use tenon_agent::replay::{Experience, StoredObs};
        let obs = StoredObs {
            image: vec![128; 10_000],
            vector: [0.001; tenon_agent::network::VECTOR_LEN],
        };
        vec![
            tenon_agent::explog::encode(&Experience::Reset(obs.clone())),
            tenon_agent::explog::encode(&Experience::Step {
                action: tenon_core::Action::wrapping(5),
                reward: -0.001,
                terminated: false,
                truncated: true,
                success: false,
                demo: true,
                taught: None,
                next: obs.clone(),
            }),
            tenon_agent::explog::encode(&Experience::Step {
                action: tenon_core::Action::wrapping(7),
                reward: 0.5,
                terminated: true,
                truncated: false,
                success: true,
                demo: false,
                taught: Some(tenon_core::Action::wrapping(13)),
                next: obs,
            }),
        ]
    };

    let checkpoint = {
        use tenon_agent::NadamState;
        use tenon_agent::learner::LearnerState;
        let state = LearnerState {
            online: vec![(vec![2, 3], vec![1.0, -2.0, 3.5, 0.0, 1e-9, 1.0])],
            target: vec![(vec![2, 3], vec![0.0; 6])],
            optimizer: NadamState {
                step: 7,
                mu_product: 0.5,
                moments: vec![Some((vec![0.1; 6], vec![0.2; 6]))],
            },
        };
        tenon_agent::checkpoint::encode(&serde_json::json!({"steps": 3, "name": "x"}), &state)
            .unwrap()
    };

    let pgm = {
        let mut p = b"P5\n# a comment\n4 3\n255\n".to_vec();
        p.extend_from_slice(&[9; 12]);
        p
    };
    let ppm = {
        let mut p = b"P6 2 2 255 ".to_vec();
        p.extend_from_slice(&[200; 12]);
        p
    };
    let png = tenon_sim::png::encode(4, 3, 1, &[50; 12]).unwrap();

    let train_toml = b"total_steps = 5000\n[replay]\ncapacity = 20000\n[learner.nadam]\nlearning_rate = 3e-4\n[env]\nstart_mode = \"random\"\n".to_vec();

    vec![
        Target {
            name: "RTDE, client to controller (v1, v2)",
            seeds: client_seeds,
            decode: rtde(Sender::Client),
        },
        Target {
            name: "RTDE, controller to client (v1, v2)",
            seeds: server_seeds,
            decode: rtde(Sender::Controller),
        },
        Target {
            name: "dashboard reply line (version)",
            seeds: vec![
                b"URSoftware 5.11.1.108318 (Sep 11 2023)".to_vec(),
                b"URSoftware 3.15.7.106331".to_vec(),
            ],
            decode: Box::new(|b| tenon_rtde::dashboard::parse_version(&text(b)).is_some()),
        },
        Target {
            name: "FT 300 stream (frames, CRC, resync) and Modbus replies",
            seeds: vec![ft300_frames.clone(), ft300_frames[5..].to_vec()],
            decode: Box::new(|b| {
                let mut p = tenon_ft::ft300::StreamParser::new();
                let frames = p.push(b);
                let _ = tenon_ft::ft300::parse_read_reply(b, 6);
                let _ = tenon_ft::ft300::parse_write_reply(b, 410, 1);
                !frames.is_empty()
            }),
        },
        Target {
            name: "Net F/T RDT record and request",
            seeds: vec![netft_record, tenon_ft::netft::request(2, 0).to_vec()],
            decode: Box::new(|b| {
                let r = tenon_ft::netft::Record::decode(b).is_ok();
                let q = tenon_ft::netft::parse_request(b).is_ok();
                r || q
            }),
        },
        Target {
            name: "Net F/T calibration XML",
            seeds: vec![xml],
            decode: Box::new(|b| tenon_ft::netft::Calibration::from_xml(&text(b)).is_ok()),
        },
        Target {
            name: "experience log record",
            seeds: log_payloads,
            decode: Box::new(|b| tenon_agent::explog::decode(b).is_some()),
        },
        Target {
            name: "checkpoint file",
            seeds: vec![checkpoint],
            decode: Box::new(|b| tenon_agent::checkpoint::decode::<serde_json::Value>(b).is_ok()),
        },
        Target {
            name: "camera file (PNG, PGM, PPM)",
            seeds: vec![png, pgm, ppm],
            decode: Box::new(|b| tenon_camera::decode::decode_gray(b, Path::new("fuzz")).is_ok()),
        },
        Target {
            name: "training config (TOML overrides)",
            seeds: vec![train_toml],
            decode: Box::new(|b| {
                tenon_agent::trainer::TrainConfig::fast()
                    .with_overrides(&text(b))
                    .is_ok()
            }),
        },
        Target {
            name: "cell file (TOML)",
            seeds: vec![example("cell-ursim.toml"), example("cell-ur5e-ft300.toml")],
            decode: Box::new(|b| {
                toml::from_str::<tenon_ur::UrCellConfig>(&text(b))
                    .ok()
                    .is_some_and(|c| c.validate().is_ok())
            }),
        },
        Target {
            name: "probe scenario (TOML)",
            seeds: vec![example("probe-tilted-insertion.toml")],
            decode: Box::new(|b| tenon_sim::scenario::Scenario::from_toml(&text(b)).is_ok()),
        },
        Target {
            name: "emulator config (TOML)",
            seeds: vec![example("ursim.toml")],
            decode: Box::new(|b| tenon_ursim::UrSimConfig::from_toml(&text(b)).is_ok()),
        },
        log_index(),
    ]
}

/// The experience log's index (seek points), as a resume reads it: whatever the index holds,
/// the survey finds the log's own records, steps and digests (a wrong answer panics, and is
/// counted); "accepted" is an index the survey could use as it was.
fn log_index() -> Target {
    use tenon_agent::explog::{ExperienceLog, LogSurvey, index_path};
    use tenon_agent::replay::{Experience, StoredObs};
    let dir = std::env::temp_dir().join(format!("tenon-fuzz-index-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("experience.log");
    let mut log = ExperienceLog::create(&path, 9).unwrap();
    let mut rng = Rng::seed_from_u64(3);
    let obs = |tag: u8| StoredObs {
        image: vec![tag; 10_000],
        vector: [f32::from(tag) * 1e-3; tenon_agent::network::VECTOR_LEN],
    };
    let mut records = 0;
    while records < 2_600 {
        log.append(&Experience::Reset(obs(records as u8))).unwrap();
        records += 1;
        let len = 1 + rng.below(40);
        for k in 0..len {
            log.append(&Experience::Step {
                action: tenon_core::Action::wrapping(rng.below(33) as usize),
                reward: 0.1,
                terminated: k + 1 == len,
                truncated: false,
                success: false,
                demo: false,
                taught: None,
                next: obs(k as u8),
            })
            .unwrap();
            records += 1;
        }
    }
    log.sync().unwrap();
    drop(log);
    let truth = LogSurvey::new(&path, records, false).unwrap();
    let good = std::fs::read(index_path(&path)).unwrap();
    assert!(good.len() > 20 + 2 * 40, "the log has seek points");
    Target {
        name: "experience log index (seek points)",
        seeds: vec![good],
        decode: Box::new(move |b| {
            std::fs::write(index_path(&path), b).unwrap();
            let s = LogSurvey::checked(&path, records, Some(truth.digest)).unwrap();
            assert_eq!(
                (s.records, s.steps, s.good_len, s.digest, s.digest_at),
                (
                    truth.records,
                    truth.steps,
                    truth.good_len,
                    truth.digest,
                    truth.digest_at
                )
            );
            !s.read_whole_log()
        }),
    }
}

#[test]
fn no_decoder_panics_on_mutated_or_random_input() {
    let n: u64 = std::env::var("TENON_FUZZ_INPUTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3_000);
    // Caught panics would print a message each; the count and the first input say enough.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut rows = Vec::new();
    for t in targets() {
        let (panics, refused, first) = run(&t, n, 17);
        rows.push((t.name, panics, refused, first));
    }
    std::panic::set_hook(hook);
    println!("| decoder | inputs tried | panics | refused |");
    println!("|---|---:|---:|---:|");
    for (name, panics, refused, _) in &rows {
        println!("| {name} | {n} | {panics} | {refused} |");
    }
    for (name, panics, _, first) in &rows {
        assert_eq!(*panics, 0, "{name} panicked on {first:?}");
    }
}
