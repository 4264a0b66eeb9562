//! The emulated controller against a UR's behaviour.
use super::motion::Profile;
use super::*;
use nalgebra::UnitQuaternion;

fn robot() -> Robot {
    let cfg = UrSimConfig {
        sensor: tenon_sim::FtSensorConfig::ideal(),
        ..Default::default()
    };
    Robot::new(&cfg).unwrap()
}

fn write(r: &mut Robot, ints: &[(usize, i32)], doubles: &[(usize, f64)]) {
    let mut f: Vec<(String, Value)> = ints
        .iter()
        .map(|(k, v)| (format!("input_int_register_{k}"), Value::Int32(*v)))
        .collect();
    f.extend(
        doubles
            .iter()
            .map(|(k, v)| (format!("input_double_register_{k}"), Value::Double(*v))),
    );
    r.write_inputs(&f);
}

/// The registers of a moveL at 10 mm/s and 0.5 m/s^2.
fn write_move_l(r: &mut Robot, goal: &Pose, asynchronous: bool) {
    let p = goal.to_ur();
    let mut doubles: Vec<(usize, f64)> = p.iter().copied().enumerate().collect();
    doubles.extend([(6, 0.01), (7, 0.5)]);
    write(
        r,
        &[(0, cmd::MOVE_L), (1, i32::from(asynchronous))],
        &doubles,
    );
}

#[test]
fn trapezoid_profile_reaches_the_end_with_zero_speed() {
    for (v, a) in [(1.0, 10.0), (10.0, 1.0), (0.5, 0.5)] {
        let p = Profile::new(v, a);
        let (s, ds) = p.at(p.total);
        assert!((s - 1.0).abs() < 1e-12 && ds.abs() < 1e-12, "{v} {a}");
        let (s0, _) = p.at(0.0);
        assert_eq!(s0, 0.0);
        // Monotone.
        let mut last = 0.0;
        for k in 0..=100 {
            let (s, _) = p.at(p.total * k as f64 / 100.0);
            assert!(s >= last - 1e-15);
            last = s;
        }
    }
}

#[test]
fn sync_movel_reports_done_only_after_arriving() {
    let mut r = robot();
    r.load_program(0, false);
    let start = r.sim.base_from_tcp();
    let mut goal = start;
    goal.translation_m.z -= 5e-3;
    write_move_l(&mut r, &goal, false);
    let mut ticks = 0;
    while r.out_int[0] != 2 {
        r.tick(0.002);
        ticks += 1;
        assert!(ticks < 1000, "never done");
    }
    // 5 mm at 10 mm/s with 20 ms ramps: about 0.52 s.
    assert!((250..=270).contains(&ticks), "{ticks} ticks");
    let (d, _) = r.sim.base_from_tcp().distance_to(&goal);
    assert!(d < 1e-9);
    write(&mut r, &[(0, cmd::CLEAR)], &[]);
    r.tick(0.002);
    assert_eq!(r.out_int[0], 1);
}

#[test]
fn pressing_on_the_plate_raises_a_protective_stop_and_backs_off() {
    let mut r = robot();
    r.cfg.protective_stop_force_n = 30.0;
    r.load_program(0, false);
    // Off the hole by 5 mm, then straight down into the plate.
    let hole = r.sim.params().base_from_hole;
    let over = hole
        * Pose::new(
            Vector3::new(5e-3, 0.0, 41e-3),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
    r.sim.teleport(over).unwrap();
    let into_plate = hole
        * Pose::new(
            Vector3::new(5e-3, 0.0, 38e-3),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
    write_move_l(&mut r, &into_plate, true);
    for _ in 0..400 {
        r.tick(0.002);
    }
    assert_eq!(r.safety_mode, SAFETY_PROTECTIVE_STOP);
    assert_eq!(r.safety_bits, safety_bits::PROTECTIVE_STOPPED);
    assert_eq!(r.protective_stops, 1);
    let f = Vector3::new(r.tcp_force[0], r.tcp_force[1], r.tcp_force[2]).norm();
    assert!(f <= 30.0, "{f} N after backing off");
    assert!(r.unlock_protective_stop());
    assert_eq!(r.safety_mode, SAFETY_NORMAL);
}

#[test]
fn speedl_stops_when_the_client_goes_silent() {
    let mut r = robot();
    r.cfg.watchdog_s = 0.05;
    r.load_program(0, false);
    write(
        &mut r,
        &[(0, cmd::SPEED_L)],
        &[(0, 0.01), (6, 0.5), (7, 0.0)],
    );
    for _ in 0..20 {
        r.tick(0.002);
    }
    assert!(r.lin_vel.x > 0.0);
    std::thread::sleep(std::time::Duration::from_millis(80));
    for _ in 0..100 {
        r.tick(0.002);
    }
    assert!(matches!(r.motion, Motion::Idle), "{:?}", r.motion);
    assert_eq!(r.lin_vel.norm(), 0.0);
}
