//! tenon-ur's client against the emulator, on loopback with ephemeral ports.
#![allow(clippy::unwrap_used)]

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use tenon_core::{Pose, Wrench};
use tenon_rtde::UrError;
use tenon_rtde::client::{RtdeClient, Timeouts};
use tenon_rtde::robot::{UrConfig, UrRobot, runtime};
use tenon_task::cell::{Cell, PollAction};
use tenon_ur::UrCell;
use tenon_ursim::{UrSim, UrSimConfig};

fn emulator(time_scale: f64) -> UrSim {
    let cfg = UrSimConfig {
        time_scale,
        ..UrSimConfig::on_free_ports()
    };
    UrSim::start(&cfg).unwrap()
}

fn config(sim: &UrSim) -> UrConfig {
    sim.ur_config()
}

fn down(p: &Pose, mm: f64) -> Pose {
    let mut q = *p;
    q.translation_m.z -= mm * 1e-3;
    q
}

#[test]
fn the_servers_bind_loopback_by_default() {
    let sim = emulator(1.0);
    assert!(sim.rtde_addr().ip().is_loopback());
    assert!(sim.dashboard_addr().ip().is_loopback());
    assert!(sim.script_addr().ip().is_loopback());
    assert_eq!(UrSimConfig::default().bind, "127.0.0.1");
}

#[test]
fn connect_uploads_the_program_and_streams_the_state() {
    let sim = emulator(1.0);
    let mut robot = UrRobot::connect(&config(&sim)).unwrap();
    assert_eq!(robot.controller_version(), [5, 11, 1, 108318]);
    let st = robot.state().unwrap();
    assert_eq!(st.robot_mode, 7);
    assert_eq!(st.safety_mode, 1);
    assert_eq!(st.runtime_state, runtime::PLAYING);
    assert_eq!(sim.snapshot().programs_loaded, 1);
    let (d, _) = st
        .base_from_tcp()
        .distance_to(&sim.snapshot().base_from_tcp);
    assert!(d < 1e-3, "{d}");
    // 500 Hz for an e-Series: timestamps 2 ms apart.
    let a = robot.next_state().unwrap().timestamp_s;
    let b = robot.next_state().unwrap().timestamp_s;
    assert!((b - a) >= 0.0 && (b - a) < 0.02, "{a} {b}");
    assert_eq!(
        robot.dashboard().polyscope_version().unwrap(),
        [5, 11, 1, 108318]
    );
    assert!(robot.dashboard().is_in_remote_control().unwrap());
}

#[test]
fn movel_stopl_speedl_servol_zero_and_stop_script() {
    let sim = emulator(4.0);
    let mut robot = UrRobot::connect(&config(&sim)).unwrap();
    let start = robot.state().unwrap().base_from_tcp();
    // Synchronous moveL: returns at the target.
    let goal = down(&start, 5.0);
    robot.move_l(&goal, 0.02, 0.5, false).unwrap();
    let (d, _) = robot.state().unwrap().base_from_tcp().distance_to(&goal);
    assert!(d < 1e-6, "{d} m from the goal after moveL");
    // Asynchronous moveL, then stopL on the way: stops short of the target.
    let far = down(&goal, 20.0);
    robot.move_l(&far, 0.02, 0.5, true).unwrap();
    assert!(robot.state().unwrap().async_running());
    std::thread::sleep(Duration::from_millis(100));
    robot.stop_l(1.0, false).unwrap();
    let st = robot.state().unwrap();
    assert!(!st.async_running());
    let z = st.base_from_tcp().translation_m.z;
    assert!(
        z < goal.translation_m.z - 1e-4 && z > far.translation_m.z + 1e-3,
        "{z}"
    );
    assert!(!sim.snapshot().moving);
    // speedL up, then speedStop.
    let before = robot.state().unwrap().base_from_tcp();
    robot
        .speed_l([0.0, 0.0, 0.01, 0.0, 0.0, 0.0], 0.5, 0.0)
        .unwrap();
    std::thread::sleep(Duration::from_millis(150));
    robot.speed_stop(1.0).unwrap();
    let after = robot.state().unwrap().base_from_tcp();
    assert!(after.translation_m.z > before.translation_m.z + 1e-3);
    // servoL: a stream of targets, each reached in its time.
    let mut target = after;
    for _ in 0..50 {
        target.translation_m.x += 2e-5;
        robot.servo_l(&target, 0.008, 0.1, 300.0).unwrap();
        robot.next_state().unwrap();
    }
    std::thread::sleep(Duration::from_millis(50));
    let (d, _) = robot.state().unwrap().base_from_tcp().distance_to(&target);
    assert!(d < 1e-5, "{d} m behind the servo target");
    robot.stop_l(1.0, false).unwrap();
    robot.zero_ft_sensor().unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let f = robot.state().unwrap().actual_tcp_force;
    assert!(
        f.iter().take(3).all(|v| v.abs() < 0.5),
        "{f:?} after zeroing"
    );
    robot.stop_script().unwrap();
    assert_eq!(robot.state().unwrap().runtime_state, runtime::STOPPED);
    // A command with the program stopped is an error, not a hang.
    assert!(matches!(
        robot.move_l(&start, 0.02, 0.5, false),
        Err(UrError::ProgramNotRunning { .. })
    ));
    // Reconnecting uploads the program again.
    robot.reconnect().unwrap();
    robot.move_l(&start, 0.05, 0.5, false).unwrap();
    assert_eq!(sim.snapshot().programs_loaded, 2);
}

#[test]
fn bad_arguments_are_refused_before_sending() {
    let sim = emulator(1.0);
    let mut robot = UrRobot::connect(&config(&sim)).unwrap();
    let p = robot.state().unwrap().base_from_tcp();
    assert!(matches!(
        robot.move_l(&p, 5.0, 1.0, false),
        Err(UrError::Argument(_))
    ));
    let mut nan = p;
    nan.translation_m.x = f64::NAN;
    assert!(matches!(
        robot.move_l(&nan, 0.1, 1.0, false),
        Err(UrError::Argument(_))
    ));
    assert!(matches!(
        robot.servo_l(&p, 0.008, 0.5, 300.0),
        Err(UrError::Argument(_))
    ));
}

#[test]
fn not_found_and_in_use_are_named_errors() {
    let sim = emulator(1.0);
    let mut a = RtdeClient::connect(sim.rtde_addr(), Timeouts::default()).unwrap();
    a.negotiate(2).unwrap();
    let err = a
        .setup_outputs(125.0, &["timestamp", "no_such_field"])
        .unwrap_err();
    assert!(
        matches!(&err, UrError::NotFound(f) if f == &["no_such_field"]),
        "{err}"
    );
    let names = vec!["input_int_register_30".to_string()];
    a.setup_inputs(&names).unwrap();
    let mut b = RtdeClient::connect(sim.rtde_addr(), Timeouts::default()).unwrap();
    b.negotiate(2).unwrap();
    let err = b.setup_inputs(&names).unwrap_err();
    assert!(matches!(&err, UrError::InUse(f) if f == &names), "{err}");
    // Released when its owner disconnects.
    drop(a);
    std::thread::sleep(Duration::from_millis(200));
    let r = b.setup_inputs(&names).unwrap();
    assert_eq!(r.id, 1, "input recipe ids count from 1 per connection");
}

#[test]
fn protective_stop_is_an_error_until_unlocked() {
    let sim = emulator(4.0);
    let mut robot = UrRobot::connect(&config(&sim)).unwrap();
    let start = robot.state().unwrap().base_from_tcp();
    sim.inject_protective_stop();
    let err = robot
        .move_l(&down(&start, 2.0), 0.02, 0.5, false)
        .unwrap_err();
    assert!(
        matches!(err, UrError::ProtectiveStop { safety_mode: 3 }),
        "{err}"
    );
    robot.dashboard().unlock_protective_stop().unwrap();
    std::thread::sleep(Duration::from_millis(20));
    robot.move_l(&down(&start, 2.0), 0.02, 0.5, false).unwrap();
}

#[test]
fn garbage_closes_only_its_own_connection() {
    let sim = emulator(1.0);
    let mut s = TcpStream::connect(sim.rtde_addr()).unwrap();
    s.write_all(&[0, 1, 0xff, 0xff, 0, 0]).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut b = [0u8; 16];
    assert_eq!(
        s.read(&mut b).unwrap_or(0),
        0,
        "the emulator should close it"
    );
    let mut robot = UrRobot::connect(&config(&sim)).unwrap();
    assert_eq!(robot.state().unwrap().robot_mode, 7);
}

#[test]
fn the_ur_cell_stops_a_guarded_move_within_a_cycle_of_the_poll() {
    let sim = emulator(4.0);
    let cell_cfg = common::cell_config(&sim);
    let mut cell = UrCell::connect(&cell_cfg).unwrap();
    let start = cell.base_from_tcp();
    let target = down(&start, 10.0);
    let mut polls = 0;
    let stop_after = 30;
    let mut stop_pose = None;
    let end = cell
        .move_guarded(&target, &mut |p: &Pose, _w: &Wrench| {
            polls += 1;
            if polls == stop_after {
                stop_pose = Some(*p);
                PollAction::Stop
            } else {
                PollAction::Continue
            }
        })
        .unwrap();
    assert_eq!(polls, stop_after);
    let stopped_at = stop_pose.unwrap();
    // From 10 mm/s at 2 m/s^2 the stop itself takes 25 um, plus a cycle or two of travel.
    let overshoot = stopped_at.translation_m.z - end.translation_m.z;
    assert!(
        (0.0..2e-4).contains(&overshoot),
        "{overshoot} m past the stop poll"
    );
    assert!(end.translation_m.z > target.translation_m.z + 1e-3);
    // A full move reaches its target, polling all the way.
    let mut n = 0;
    let goal = down(&end, 1.0);
    let end = cell
        .move_guarded(&goal, &mut |_: &Pose, _: &Wrench| {
            n += 1;
            PollAction::Continue
        })
        .unwrap();
    assert!(n > 10, "{n} polls for 1 mm");
    let (d, _) = end.distance_to(&goal);
    assert!(d < 1e-6, "{d} m from the goal");
    // The wrench comes in the sensor frame; in free air it is near zero.
    let w = cell.read_wrench().unwrap();
    assert!(w.force_n.norm() < 2.0, "{w:?}");
}

#[test]
fn a_robot_in_local_control_is_refused_with_the_reason() {
    let sim = UrSim::start(&UrSimConfig {
        remote_control: false,
        ..UrSimConfig::on_free_ports()
    })
    .unwrap();
    let mut c = sim.ur_config();
    // Loopback skips the check by default (as ur_rtde does); a real robot's address would not.
    c.require_remote_control = Some(true);
    let err = UrRobot::connect(&c).unwrap_err();
    assert!(err.to_string().contains("remote control"), "{err}");
    assert_eq!(sim.snapshot().programs_loaded, 0);
    c.require_remote_control = None;
    UrRobot::connect(&c).unwrap();
}
