//! The emulator cannot be killed or frozen by its clients (issue 17, items 1, 2 and 9): absurd
//! values from the wire are refused and the control loop keeps running, an absurd output rate
//! is refused without killing the connection's thread (its inputs are released), a dashboard
//! line without a newline is cut at the limit, and connections are capped and time out.
#![allow(clippy::unwrap_used)]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use tenon_rtde::client::{RtdeClient, Timeouts};
use tenon_rtde::robot::UrRobot;
use tenon_ursim::{UrSim, UrSimConfig};

fn emulator(cfg: UrSimConfig) -> UrSim {
    UrSim::start(&cfg).unwrap()
}

/// Simulated time advances: the control loop is alive.
fn assert_clock_runs(sim: &UrSim) {
    let t0 = sim.snapshot().time_s;
    std::thread::sleep(Duration::from_millis(100));
    assert!(sim.snapshot().time_s > t0, "the emulator's clock is frozen");
    sim.health().unwrap();
}

#[test]
fn an_absurd_movel_target_is_refused_and_the_clock_keeps_running() {
    let sim = emulator(UrSimConfig::on_free_ports());
    let mut robot = UrRobot::connect(&sim.ur_config()).unwrap();
    let start = robot.state().unwrap().base_from_tcp();
    let mut far = start;
    far.translation_m.x = 1e300;
    // Finite, so it passes the client; the controller must refuse it.
    let _ = robot.move_l(&far, 0.05, 0.5, false);
    assert_clock_runs(&sim);
    let (d, _) = sim.snapshot().base_from_tcp.distance_to(&start);
    assert!(d < 1e-6, "the robot moved {d} m toward an unreachable pose");
    // Out of reach but plausible: refused as well.
    let mut out = start;
    out.translation_m.x = 5.0;
    let _ = robot.move_l(&out, 0.05, 0.5, false);
    assert_clock_runs(&sim);
    // And the robot still obeys a sane move.
    let mut down = start;
    down.translation_m.z -= 1e-3;
    robot.move_l(&down, 0.02, 0.5, false).unwrap();
    let (d, _) = sim.snapshot().base_from_tcp.distance_to(&down);
    assert!(d < 1e-5, "{d}");
}

#[test]
fn an_absurd_output_rate_is_refused_and_the_inputs_stay_free() {
    let sim = emulator(UrSimConfig::on_free_ports());
    for f in [1e-300, 0.001, 1e300, f64::NAN, f64::INFINITY, -5.0] {
        let mut c = RtdeClient::connect(sim.rtde_addr(), Timeouts::default()).unwrap();
        c.negotiate(2).unwrap();
        // Refused at setup (issue 27: it used to answer recipe id 1, then fail at Start).
        let err = c.setup_outputs(f, &["timestamp"]).unwrap_err().to_string();
        assert!(err.contains("refused the output setup"), "{f} Hz: {err}");
        // The same connection still takes an input recipe: its thread is alive.
        c.setup_inputs(&["input_int_register_30".into()]).unwrap();
        c.close();
    }
    std::thread::sleep(Duration::from_millis(200));
    // Its inputs went back when it closed: another client gets them.
    let mut c = RtdeClient::connect(sim.rtde_addr(), Timeouts::default()).unwrap();
    c.negotiate(2).unwrap();
    c.setup_inputs(&["input_int_register_30".into()]).unwrap();
    assert_clock_runs(&sim);
}

#[test]
fn a_dashboard_line_without_a_newline_is_cut_at_the_limit() {
    let sim = emulator(UrSimConfig::on_free_ports());
    let mut s = TcpStream::connect(sim.dashboard_addr()).unwrap();
    s.set_write_timeout(Some(Duration::from_secs(5))).unwrap();
    let chunk = vec![b'x'; 64 * 1024];
    let mut sent = 0usize;
    // The emulator closes the connection after about 4 kB; writes fail soon after.
    while sent < 64 << 20 {
        if s.write_all(&chunk).is_err() {
            break;
        }
        sent += chunk.len();
    }
    assert!(sent < 64 << 20, "64 MB without a newline were all accepted");
    let mut d = TcpStream::connect(sim.dashboard_addr()).unwrap();
    d.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut b = [0u8; 256];
    assert!(d.read(&mut b).unwrap() > 0, "the dashboard stopped serving");
}

#[test]
fn connections_are_capped_and_silent_ones_time_out() {
    let cfg = UrSimConfig {
        max_connections: 4,
        idle_timeout_s: 0.5,
        ..UrSimConfig::on_free_ports()
    };
    let sim = emulator(cfg);
    let held: Vec<TcpStream> = (0..4)
        .map(|_| TcpStream::connect(sim.dashboard_addr()).unwrap())
        .collect();
    std::thread::sleep(Duration::from_millis(100));
    // A fifth is closed at once (after the welcome line at most).
    let mut extra = TcpStream::connect(sim.dashboard_addr()).unwrap();
    extra
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    let mut b = [0u8; 256];
    assert_eq!(
        extra.read(&mut b).unwrap_or(0),
        0,
        "a fifth connection was served"
    );
    // The four silent ones are closed after the idle timeout, and the slots come back.
    let t = Instant::now();
    for mut h in held {
        h.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut buf = Vec::new();
        let _ = h.read_to_end(&mut buf);
    }
    assert!(t.elapsed() < Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(100));
    let mut again = TcpStream::connect(sim.dashboard_addr()).unwrap();
    again
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    assert!(again.read(&mut b).unwrap() > 0);
}

#[test]
fn absurd_emulator_settings_are_refused() {
    for bad in [
        "time_scale = 1e-300",
        "tick_hz = 1e-300",
        "reach_mm = 1e300",
        "max_connections = 0",
        "idle_timeout_s = nan",
    ] {
        let e = tenon_core::error::chain(&UrSimConfig::from_toml(bad).unwrap_err());
        assert!(e.contains(bad.split(' ').next().unwrap()), "{bad}: {e}");
    }
}

/// Issue 17 item 15: if tenon stalls mid-move (no heartbeat with the state packages), the
/// control program stops the move within its watchdog time; with the heartbeat it runs on.
#[test]
fn a_stalled_client_mid_move_gets_the_move_stopped() {
    let sim = emulator(UrSimConfig::on_free_ports());
    let mut robot = UrRobot::connect(&sim.ur_config()).unwrap();
    let start = robot.state().unwrap().base_from_tcp();
    let mut far = start;
    far.translation_m.z -= 30e-3;
    // 30 mm at 20 mm/s: 1.5 s, if nobody stops it.
    robot.move_l(&far, 0.02, 0.5, true).unwrap();
    // Watched: kicked with every package for 0.5 s, it keeps moving.
    let t = Instant::now();
    while t.elapsed() < Duration::from_millis(500) {
        robot.next_state().unwrap();
        robot.kick().unwrap();
    }
    assert!(sim.snapshot().moving, "a watched move was stopped");
    // Stalled: no heartbeat. The move stops well before its end.
    std::thread::sleep(Duration::from_secs_f64(
        tenon_rtde::robot::MOVE_WATCHDOG_S + 0.4,
    ));
    let snap = sim.snapshot();
    assert!(!snap.moving, "the move went on without a heartbeat");
    let left = snap.base_from_tcp.translation_m.z - far.translation_m.z;
    assert!(left > 10e-3, "only {left} m short of the end");
    assert!(!robot.state().unwrap().async_running());
}

/// Issue 27 item 5: an output recipe too large for one data package is refused at setup,
/// not accepted to stream nothing.
#[test]
fn an_output_recipe_too_large_for_one_package_is_refused_at_setup() {
    let sim = emulator(UrSimConfig::on_free_ports());
    let mut c = RtdeClient::connect(sim.rtde_addr(), Timeouts::default()).unwrap();
    c.negotiate(2).unwrap();
    let names = vec!["actual_TCP_pose"; 1400];
    let err = c.setup_outputs(125.0, &names).unwrap_err().to_string();
    assert!(err.contains("refused the output setup"), "{err}");
    // One that fits streams.
    let names = vec!["actual_TCP_pose"; 1300];
    c.setup_outputs(125.0, &names).unwrap();
    c.start().unwrap();
    assert_clock_runs(&sim);
}

/// Issue 27 item 5: a client that sets up a heavy recipe at the full rate and then stops
/// reading loses its connection when a write times out; the emulator serves others meanwhile
/// and shuts down promptly (it took 19 s after SIGINT before).
#[test]
fn a_client_that_stops_reading_is_closed_and_shutdown_is_prompt() {
    let sim = emulator(UrSimConfig::on_free_ports());
    let mut greedy = RtdeClient::connect(sim.rtde_addr(), Timeouts::default()).unwrap();
    greedy.negotiate(2).unwrap();
    let names = vec!["actual_TCP_pose"; 1300];
    greedy.setup_outputs(500.0, &names).unwrap();
    greedy.start().unwrap();
    // It reads nothing from here on, while 31 MB/s are sent to it.
    std::thread::sleep(Duration::from_secs(3));
    let mut other = RtdeClient::connect(sim.rtde_addr(), Timeouts::default()).unwrap();
    other.negotiate(2).unwrap();
    other.setup_outputs(125.0, &["timestamp"]).unwrap();
    assert_clock_runs(&sim);
    let t = Instant::now();
    sim.shutdown();
    // Every write waits at most a second, every read 50 ms.
    assert!(
        t.elapsed() < Duration::from_secs(5),
        "shutdown took {:?}",
        t.elapsed()
    );
    drop(greedy);
}

/// Issue 27 item 5: silent connections cannot lock the others out: when a server is full, a
/// newcomer evicts the connection silent the longest.
#[test]
fn silent_connections_give_way_to_a_new_client() {
    let cfg = UrSimConfig {
        max_connections: 16,
        idle_timeout_s: 600.0,
        ..UrSimConfig::on_free_ports()
    };
    let sim = emulator(cfg);
    let silent: Vec<TcpStream> = (0..16)
        .map(|_| TcpStream::connect(sim.rtde_addr()).unwrap())
        .collect();
    std::thread::sleep(Duration::from_millis(1500));
    let mut c = RtdeClient::connect(sim.rtde_addr(), Timeouts::default()).unwrap();
    c.negotiate(2).unwrap();
    c.setup_outputs(125.0, &["timestamp"]).unwrap();
    // Exactly one silent connection was closed for it.
    let mut closed = 0;
    for mut s in silent {
        s.set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        let mut b = [0u8; 16];
        if matches!(s.read(&mut b), Ok(0)) {
            closed += 1;
        }
    }
    assert_eq!(closed, 1);
}
