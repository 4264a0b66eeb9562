//! Policies that are not learned: the random policy (what an untrained agent does) and the
//! classical strategy a user would pick instead of learning, a spiral search, in three forms:
//! blind (centred where it starts), sighted (moving over the hole the camera shows first,
//! [`crate::sight`]) and guided (told where the hole is: privileged, for experiments).
//!
//! All act through the same environment, action set and TCS as the agent.

use std::sync::Arc;

use tenon_core::image::CropRays;
use tenon_core::{Action, Rng};

use crate::env::Observation;
use crate::error::TaskError;
use crate::sight::{SightConfig, sight_hole};

/// Anything that picks actions from observations.
pub trait Policy {
    /// Called at every episode start.
    fn reset(&mut self, seed: u64);
    /// The next action; an error when the policy cannot pick one.
    fn act(&mut self, observation: &Observation) -> Result<Action, TaskError>;
    /// A short name for tables.
    fn name(&self) -> String;
    /// Called after [`Policy::reset`] with the episode's error of the hole-centre estimate
    /// (estimate minus the taught hole centre, metres, in the plate's plane; what
    /// `PegInHoleEnv::hole_estimate_error_m` gives). Only a teacher that is told where the
    /// hole is uses it; the default ignores it.
    fn set_hole_estimate_error(&mut self, _error_m: [f64; 2]) {}
    /// Called after [`Policy::reset`] with the cell's camera calibration, if it has one
    /// (`Cell::crop_rays`). Only a policy that reads the image geometrically uses it; the
    /// default ignores it.
    fn set_camera(&mut self, _rays: Option<&CropRays>) {}
    /// The action values the last [`Policy::act`] chose by, in action-index order (an agent's
    /// 33 Q-values), for a recording of the episode; `None` for a policy without values
    /// (the default).
    fn values(&self) -> Option<&[f32]> {
        None
    }
    /// Stall escapes taken since the last [`Policy::reset`] ([`crate::stall::Escaping`]:
    /// runs of random moves, not the policy's own choice), for the episode's record; 0 for a
    /// policy that never escapes (the default).
    fn escapes(&self) -> u32 {
        0
    }
}

/// Uniform over the 33 actions.
#[derive(Debug, Clone)]
pub struct RandomPolicy {
    rng: Rng,
}

impl Default for RandomPolicy {
    fn default() -> Self {
        Self {
            rng: Rng::seed_from_u64(0),
        }
    }
}

impl Policy for RandomPolicy {
    fn reset(&mut self, seed: u64) {
        self.rng = Rng::derive(seed, "random-policy");
    }

    fn act(&mut self, _: &Observation) -> Result<Action, TaskError> {
        Ok(Action::uniform(&mut self.rng))
    }

    fn name(&self) -> String {
        "random".into()
    }
}

/// What a spiral search knows of where the hole is before it touches the plate.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Guidance {
    /// Nothing: the spiral is centred where the search starts.
    #[default]
    Blind,
    /// The hole the camera shows ([`crate::sight`]), through the cell's calibration (given
    /// by [`Policy::set_camera`]): clear of the plate, the search moves over it, then goes
    /// down and spirals around the last place it saw it. It reads only the observation.
    Sighted {
        /// The camera's calibration; `None` until the cell gives it.
        rays: Option<Arc<CropRays>>,
        /// How the hole is picked out of the image.
        sight: SightConfig,
    },
    /// Told where the taught hole centre is ([`Policy::set_hole_estimate_error`]): exact in
    /// the simulator, which no cell knows so well. Privileged: an opt-in teacher for
    /// experiments.
    Told,
}

/// Spiral search: find the plate, then sweep an Archimedean spiral around the start while
/// pressing lightly; where the plate gives way under the peg (it has slipped over the
/// chamfer) or the contact pushes it sideways (an edge of the hole), follow the push and go
/// down; where the pocket twists the peg about its axis (a rectangular peg off its yaw, on the
/// chamfer), follow the twist. With [`Guidance`], it first moves over the hole clear of the
/// plate. Moves only by the 33 actions, under the TCS like the agent.
#[derive(Debug, Clone, PartialEq)]
pub struct SpiralPolicy {
    /// Distance between the spiral's turns, metres. Default 0.8 mm: below the 1 mm chamfer's
    /// capture width, so no hole position is skipped.
    pub pitch_m: f64,
    /// Arc length per lateral step, metres. Default 0.5 mm.
    pub step_m: f64,
    /// Pressing force that counts as touching the plate, N. Default 1 (one 0.1 mm step of the
    /// default compliance is 2 N; the TCS warns at 5 N).
    pub touch_force_n: f64,
    /// Lateral force that says an edge of the hole is pushing the peg, N. Default 1.5.
    pub edge_force_n: f64,
    /// Moment about the tool axis that says the pocket's edges are turning the peg, N m.
    /// Default 0.015: a yawed rectangular peg pressed onto its pocket's chamfer read
    /// 0.04-0.06 N m (README); the sensor's noise is a tenth of that.
    pub twist_moment_nm: f64,
    /// Descent below the plate's height that says the peg has dropped into the chamfer or the
    /// bore, metres. Default 0.3 mm.
    pub drop_depth_m: f64,
    /// The tool's axial stiffness (arm, gripper and sensor in series), N/m: how far pressing
    /// sinks the TCP with the peg held up by the plate. Default 20 000 (the simulator's 20
    /// N/mm; an integrator measures it by pressing on the plate).
    pub axial_stiffness_n_per_m: f64,
    /// Height of the TCP above the plate when the peg's bottom touches it (`z_peg` for a tool
    /// pointing down), metres, if the cell knows the plate's height; otherwise the policy
    /// learns it from the first touch. Default unknown.
    pub plate_tcp_height_m: Option<f64>,
    /// Where the search looks for the hole before touching the plate. Default blind.
    pub guidance: Guidance,
    /// How near the hole, along each axis of the plate, a guided or sighted search must be
    /// before it goes down, metres. Default 0.15 mm (the guided search's, told the hole
    /// exactly); the sighted search's is 0.5 mm: half the 1 mm lead-in, more than its
    /// sighting's error, so that "over the hole" is a target of three pixels, not one.
    pub aim_tolerance_m: f64,
    /// Steps a sighted search takes away from the camera while the hole stays hidden, before
    /// it searches blind. Default 4.
    pub hidden_steps_max: u32,
    /// The size of a sighted search's steps down over the hole, clear of the plate: 0, 1 or 2
    /// (0.1, 0.5 or 1 mm). Default 1: two steps from the start to the plate, each a chance
    /// to correct the aim on a closer view.
    pub descent_size: usize,
    /// Steps a sighted search presses on the plate over where it sees the hole, without the
    /// peg dropping, before it spirals around that place instead. Default 8.
    pub pressed_steps_max: u32,
    /// Steps pressed into the hole without the peg going 0.05 mm deeper, after which it counts
    /// as jammed: resting on the bore's edge at the foot of the chamfer, pushed aside by less
    /// than `edge_force_n`. Default 4.
    pub jammed_steps: u32,
    /// Lateral force that a jammed peg follows, N, for `easing_steps` of 0.1 mm in the
    /// direction it read. Default 0.3 (the sensor's noise is a tenth of that).
    pub jammed_force_n: f64,
    /// Steps a jammed peg follows one reading of the push. Default 3: one 0.1 mm step flips
    /// the push as often as it frees the peg, and a search that read it anew every step
    /// went back and forth for the whole episode.
    pub easing_steps: u32,
    state: SpiralState,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct SpiralState {
    angle_rad: f64,
    origin: Option<[f64; 2]>,
    surface_z: Option<f64>,
    inserting: bool,
    hidden_steps: u32,
    pressed_steps: u32,
    /// The direction of the last turn that followed a twist (+1 or -1; 0 none yet).
    last_twist: i8,
    /// Times a followed twist turned back the way the one before came.
    twist_reversals: u32,
    /// The peg's deepest point so far (the TCP's height less the tool's sinking), once
    /// inserting.
    deepest_z: Option<f64>,
    /// Steps pressed into the hole without going deeper.
    stuck_steps: u32,
    /// The push a jammed peg is following (action frame), and the steps left of it.
    easing: Option<([f64; 2], u32)>,
}

const FRESH: SpiralState = SpiralState {
    angle_rad: 0.0,
    origin: None,
    surface_z: None,
    inserting: false,
    hidden_steps: 0,
    pressed_steps: 0,
    last_twist: 0,
    twist_reversals: 0,
    deepest_z: None,
    stuck_steps: 0,
    easing: None,
};

impl Default for SpiralPolicy {
    fn default() -> Self {
        Self {
            pitch_m: 0.8e-3,
            step_m: 0.5e-3,
            touch_force_n: 1.0,
            edge_force_n: 1.5,
            twist_moment_nm: 0.015,
            drop_depth_m: 0.3e-3,
            axial_stiffness_n_per_m: 20e3,
            plate_tcp_height_m: None,
            guidance: Guidance::Blind,
            aim_tolerance_m: 0.15e-3,
            hidden_steps_max: 4,
            pressed_steps_max: 8,
            descent_size: 1,
            jammed_steps: 4,
            jammed_force_n: 0.3,
            easing_steps: 3,
            state: FRESH,
        }
    }
}

/// The translation action `3 * direction + size` (see `tenon_core::action`).
fn translate(direction: usize, size: usize) -> Action {
    Action::wrapping(3 * direction + size)
}

const PLUS_X: usize = 0;
const MINUS_X: usize = 1;
const PLUS_Y: usize = 2;
const MINUS_Y: usize = 3;
const DOWN: usize = 4;
const PLUS_RZ: usize = 9;
const MINUS_RZ: usize = 10;

/// Reversals of the followed twist after which a search takes the peg's yaw as found.
const TWIST_REVERSALS_MAX: u32 = 2;

/// The turn that follows a moment `mz` about the tool axis (sensor frame, N m), as a wrist
/// held loosely would: the edges of a rectangular pocket's chamfer turn a peg that is off its
/// yaw toward it. The sensor's z axis points down the tool, against the action frame's, so a
/// negative reading is a `+Rz` push.
fn follow_twist(mz: f64) -> Action {
    Action::wrapping(3 * if mz < 0.0 { PLUS_RZ } else { MINUS_RZ } + 2)
}

/// The smallest step toward `(dx, dy)` (action frame) along its larger component.
fn toward(dx: f64, dy: f64, size: usize) -> Action {
    if dx.abs() >= dy.abs() {
        translate(if dx >= 0.0 { PLUS_X } else { MINUS_X }, size)
    } else {
        translate(if dy >= 0.0 { PLUS_Y } else { MINUS_Y }, size)
    }
}

/// The step over a hole `(dx, dy)` away (action frame): the largest that does not overshoot,
/// along the larger component; `None` within `tolerance_m` (over it).
fn approach(dx: f64, dy: f64, tolerance_m: f64) -> Option<Action> {
    let error = dx.abs().max(dy.abs());
    (error >= tolerance_m).then(|| {
        let size = if error >= 1.0e-3 {
            2
        } else if error >= 0.5e-3 {
            1
        } else {
            0
        };
        toward(dx, dy, size)
    })
}

/// A hole-frame displacement expressed along the action frame's x and y, for a tool turned by
/// `yaw` about its axis from pointing straight down (the action frame's x is then at `-yaw`
/// in the plate's plane, its y at `90 deg - yaw`).
fn to_action_frame(dx: f64, dy: f64, yaw: f64) -> (f64, f64) {
    let (c, s) = (yaw.cos(), yaw.sin());
    (dx * c - dy * s, dx * s + dy * c)
}

/// The move over a hole at `hole_m` (x, y in the pose's frame, metres) from `pose` (an
/// [`Observation::pose`]): the guided search's, the largest step along the larger component
/// that does not overshoot; `None` within `tolerance_m` of it along both axes of the action
/// frame. Hindsight labelling uses it with the place where an episode's peg went in
/// (`tenon_agent`'s `replay.hindsight_aim_mm`): what the cell learned by inserting, not what
/// the simulator knows.
pub fn aim_at(pose: &[f64; 6], hole_m: [f64; 2], tolerance_m: f64) -> Option<Action> {
    let (dx, dy) = to_action_frame(hole_m[0] - pose[0], hole_m[1] - pose[1], pose[5]);
    approach(dx, dy, tolerance_m)
}

impl SpiralPolicy {
    /// A spiral search that knows where the plate is: the TCP height above the plate at which
    /// the peg's bottom touches it.
    pub fn with_plate_height(plate_tcp_height_m: f64) -> Self {
        Self {
            plate_tcp_height_m: Some(plate_tcp_height_m),
            ..Self::default()
        }
    }

    /// The teacher of [`crate::policy`]'s guided demonstrations: a spiral search that knows
    /// the plate's height and is told, through [`Policy::set_hole_estimate_error`], where the
    /// taught hole centre is (exactly, in the simulator; the integrator's taught pose, on a
    /// robot). Before touching the plate it moves over that centre in the largest steps that do
    /// not overshoot; then it goes down and searches as the blind spiral does, centred there,
    /// which covers the peg's offset in the gripper. Its moves depend on where the hole is,
    /// which the camera shows, so an agent can learn them from its own observations; the blind
    /// search's moves depend only on where it started.
    pub fn guided(plate_tcp_height_m: f64) -> Self {
        Self {
            guidance: Guidance::Told,
            ..Self::with_plate_height(plate_tcp_height_m)
        }
    }

    /// The sighted search: a spiral search that knows the plate's height and moves over the
    /// hole the camera shows before it goes down ([`Guidance::Sighted`]); the calibration
    /// comes from the cell, through [`Policy::set_camera`]. It reads only the observation
    /// (the image, the pose relative to the estimate and the wrench).
    pub fn sighted(plate_tcp_height_m: f64) -> Self {
        Self {
            guidance: Guidance::Sighted {
                rays: None,
                sight: SightConfig::default(),
            },
            aim_tolerance_m: 0.5e-3,
            ..Self::with_plate_height(plate_tcp_height_m)
        }
    }

    /// The sighted search's move, when it sees the hole in the crop (or the peg hides it):
    /// over the hole, then down; `None` when it has nothing to go on (no image, no plate yet,
    /// or it has been hidden or pressing too long), and the spiral takes over.
    fn sighted_step(
        &mut self,
        obs: &Observation,
        plate: Option<f64>,
        touching: bool,
    ) -> Option<Action> {
        let [x, y, z] = [obs.pose[0], obs.pose[1], obs.pose[2]];
        let Guidance::Sighted {
            rays: Some(rays),
            sight,
        } = &self.guidance
        else {
            return None;
        };
        if self.state.hidden_steps >= self.hidden_steps_max
            || self.state.pressed_steps >= self.pressed_steps_max
        {
            return None;
        }
        let (Some(image), Some(plate)) = (obs.image.as_deref(), plate) else {
            return None;
        };
        // What it does depends on what it sees now (and the few counters below), not on
        // where it started: moves an agent can learn from its own observations.
        // The plate lies `z` down the tool (tilts are small), the peg's bottom at the
        // height the TCP has when it touches the plate.
        match sight_hole(image, rays, z, plate, sight) {
            Some(seen) => {
                // TCP axes to the action frame's: x along x, y against y.
                let [cx, cy] = seen.centre_in_tcp_m;
                let (dx, dy) = (cx, -cy);
                // Remember it in the pose's frame: the spiral's centre if it comes to
                // that.
                let (ex, ey) = to_action_frame(dx, dy, -obs.pose[5]);
                self.state.origin = Some([x + ex, y + ey]);
                if let Some(a) = approach(dx, dy, self.aim_tolerance_m) {
                    return Some(a);
                }
                // Over it: down, in the largest steps clear of the plate (a Warning
                // stops one that meets it, after 0.25 mm of pressing at the default
                // compliance), in the smallest on it. Pressing on the plate where it sees
                // the hole, for long, means the sighting is off: then it spirals.
                if touching {
                    self.state.pressed_steps += 1;
                    return Some(translate(DOWN, 0));
                }
                return Some(translate(DOWN, self.descent_size));
            }
            None if !touching => {
                // Hidden: the peg stands between the hole and the camera. Step away
                // from the camera (its side, in the action frame: x along x, y
                // against y).
                self.state.hidden_steps += 1;
                let o = rays.origin_in_tcp();
                return Some(toward(-o.x, o.y, 2));
            }
            None => {}
        }
        None
    }

    /// The move that frees a peg jammed at the foot of the chamfer, on the bore's edge: once
    /// pressed for `jammed_steps` without going deeper, it follows the lateral push that a
    /// free descent ignores (below `edge_force_n`), as a compliant wrist would, for
    /// `easing_steps` of 0.1 mm; then presses again. `None` while the peg goes deeper, and
    /// when nothing pushes it aside. It reads only the wrench and the TCP's height.
    /// `push` is the lateral force in the action frame, `mz` the sensor's moment about the
    /// tool axis.
    fn ease_jam(
        &mut self,
        push: [f64; 2],
        mz: f64,
        depth_z: f64,
        touching: bool,
    ) -> Option<Action> {
        if self.state.deepest_z.is_none_or(|d| depth_z < d - 0.05e-3) {
            self.state.deepest_z = Some(depth_z);
            self.state.stuck_steps = 0;
            self.state.easing = None;
            return None;
        }
        if let Some((push, left)) = self.state.easing {
            self.state.easing = (left > 1).then_some((push, left - 1));
            return Some(toward(push[0], push[1], 0));
        }
        if !touching {
            return None;
        }
        self.state.stuck_steps += 1;
        if self.state.stuck_steps < self.jammed_steps {
            return None;
        }
        // A peg off its yaw jams on the bore's corners however it is pushed aside: turn it
        // as the twist says first (the twist rule above stops after its reversals).
        if mz.abs() >= self.twist_moment_nm {
            self.state.stuck_steps = 0;
            return Some(follow_twist(mz));
        }
        if push[0].hypot(push[1]) < self.jammed_force_n {
            return None;
        }
        self.state.stuck_steps = 0;
        self.state.easing = (self.easing_steps > 1).then_some((push, self.easing_steps - 1));
        Some(toward(push[0], push[1], 0))
    }

    fn spiral_step(&mut self, x: f64, y: f64, yaw: f64, origin: [f64; 2]) -> Action {
        // Next point of r = pitch * angle / (2 pi), one step of arc length ahead.
        let r_now = self.pitch_m * self.state.angle_rad / std::f64::consts::TAU;
        self.state.angle_rad += self.step_m / r_now.max(self.step_m);
        let r = self.pitch_m * self.state.angle_rad / std::f64::consts::TAU;
        let (dx, dy) = to_action_frame(
            origin[0] + r * self.state.angle_rad.cos() - x,
            origin[1] + r * self.state.angle_rad.sin() - y,
            yaw,
        );
        let error = dx.abs().max(dy.abs());
        let size = if error >= 0.75e-3 {
            2
        } else if error >= 0.3e-3 {
            1
        } else {
            0
        };
        toward(dx, dy, size)
    }
}

impl Policy for SpiralPolicy {
    fn reset(&mut self, _seed: u64) {
        self.state = FRESH;
    }

    fn set_hole_estimate_error(&mut self, error_m: [f64; 2]) {
        if self.guidance == Guidance::Told {
            // The observed pose is relative to the estimate: the hole sits at minus its error.
            self.state.origin = Some([-error_m[0], -error_m[1]]);
        }
    }

    fn set_camera(&mut self, given: Option<&CropRays>) {
        if let Guidance::Sighted { rays, .. } = &mut self.guidance
            && rays.as_deref() != given
        {
            *rays = given.map(|r| Arc::new(r.clone()));
        }
    }

    fn act(&mut self, obs: &Observation) -> Result<Action, TaskError> {
        let [x, y, z] = [obs.pose[0], obs.pose[1], obs.pose[2]];
        let origin = *self.state.origin.get_or_insert([x, y]);
        // Pressing on the plate pushes the peg up: a negative Fz in the tool-down sensor frame.
        // The sensor's y axis is the action frame's -y.
        let press = -obs.wrench[2];
        let (fx, fy) = (obs.wrench[0], -obs.wrench[1]);
        let touching = press >= self.touch_force_n;
        if touching {
            self.state.surface_z = Some(self.state.surface_z.map_or(z, |s: f64| s.max(z)));
        }
        let plate = self.plate_tcp_height_m.or(self.state.surface_z);
        // Pressing sinks the TCP by the tool's compliance without the peg going anywhere:
        // the peg's own depth is the TCP's less that.
        let sunk = press.max(0.0) / self.axial_stiffness_n_per_m;
        if plate.is_some_and(|surface| z + sunk < surface - self.drop_depth_m) {
            self.state.inserting = true;
        }
        // The pocket's chamfer turns a peg that is off its yaw: follow the twist first (a
        // rectangular peg cannot go in until its yaw is within the clearance's 0.25 deg; a
        // round peg reads no such moment). Only a measured moment drives this, so the turn
        // is one an agent can learn from what it senses.
        // Once the twist has turned the peg back and forth twice, its yaw is within a step of
        // the pocket's and the moment left is the contact's, not the yaw's: stop following it.
        if touching
            && obs.wrench[5].abs() >= self.twist_moment_nm
            && self.state.twist_reversals < TWIST_REVERSALS_MAX
        {
            let sign = if obs.wrench[5] < 0.0 { 1 } else { -1 };
            if self.state.last_twist == -sign {
                self.state.twist_reversals += 1;
            }
            self.state.last_twist = sign;
            return Ok(follow_twist(obs.wrench[5]));
        }
        // An edge pushes the peg sideways: follow the push, toward the hole's axis.
        if touching && fx.hypot(fy) >= self.edge_force_n {
            return Ok(toward(fx, fy, 0));
        }
        if self.state.inserting {
            if let Some(action) = self.ease_jam([fx, fy], obs.wrench[5], z + sunk, touching) {
                return Ok(action);
            }
            return Ok(translate(DOWN, if touching { 0 } else { 2 }));
        }
        if self.guidance == Guidance::Told && !touching && !self.state.inserting {
            // Clear of the plate: over the hole. The wrist's turn (a rectangular peg's yaw)
            // is left to the twist the pocket gives, above.
            if let Some(a) = aim_at(&obs.pose, origin, self.aim_tolerance_m) {
                return Ok(a);
            }
        }
        if let Guidance::Sighted { rays: None, .. } = self.guidance {
            return Err(TaskError::Policy(
                "the sighted search needs the cell's camera and its calibration (the rays of \
                 the crop's pixels in the TCP frame), and this cell gives none"
                    .into(),
            ));
        }
        if let Some(action) = self.sighted_step(obs, plate, touching) {
            return Ok(action);
        }
        if !touching {
            // Find (or keep) the plate in the smallest steps: 2 N apart at the default
            // compliance, well below the TCS warning level.
            return Ok(translate(DOWN, 0));
        }
        // The wrist's turn from pointing straight down (AASM), for small tilts.
        Ok(self.spiral_step(x, y, obs.pose[5], origin))
    }

    fn name(&self) -> String {
        match self.guidance {
            Guidance::Blind => "spiral",
            Guidance::Sighted { .. } => "sighted",
            Guidance::Told => "guided",
        }
        .into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs_at(x: f64, y: f64, yaw: f64) -> Observation {
        Observation {
            image: None,
            pose: [x, y, 0.05, 0.0, 0.0, yaw],
            wrench: [0.0; 6],
        }
    }

    #[test]
    fn the_guided_teacher_moves_over_the_hole_before_going_down() {
        let mut p = SpiralPolicy::guided(0.05);
        p.reset(0);
        // The estimate is 2 mm along +x of the hole: the hole is at x = -2 mm in the pose.
        p.set_hole_estimate_error([2e-3, 0.0]);
        assert_eq!(
            p.act(&obs_at(0.0, 0.0, 0.0)).unwrap(),
            translate(MINUS_X, 2)
        );
        assert_eq!(
            p.act(&obs_at(-1.4e-3, 0.0, 0.0)).unwrap(),
            translate(MINUS_X, 1)
        );
        assert_eq!(
            p.act(&obs_at(-1.8e-3, 0.0, 0.0)).unwrap(),
            translate(MINUS_X, 0)
        );
        // Over it: down.
        assert_eq!(
            p.act(&obs_at(-1.95e-3, 0.0, 0.0)).unwrap(),
            translate(DOWN, 0)
        );
        // With the wrist turned a quarter turn, hole-frame -x is the action frame's +y.
        p.reset(1);
        p.set_hole_estimate_error([2e-3, 0.0]);
        let yaw = std::f64::consts::FRAC_PI_2;
        assert_eq!(
            p.act(&obs_at(0.0, 0.0, yaw)).unwrap(),
            translate(MINUS_Y, 2)
        );
        assert_eq!(p.name(), "guided");
    }

    fn pressed_with_twist(mz: f64) -> Observation {
        Observation {
            wrench: [0.0, 0.0, -3.0, 0.0, 0.0, mz],
            ..obs_at(0.0, 0.0, 0.0)
        }
    }

    #[test]
    fn the_searches_follow_a_measured_twist_but_keep_aasms_turn() {
        for mut p in [SpiralPolicy::guided(0.05), SpiralPolicy::default()] {
            p.reset(0);
            p.set_hole_estimate_error([0.0, 0.0]);
            // A peg that AASM turned a quarter turn, in the air: no turning back.
            assert_eq!(
                p.act(&obs_at(0.0, 0.0, std::f64::consts::FRAC_PI_2))
                    .unwrap(),
                translate(DOWN, 0)
            );
            // Pressed on the pocket's chamfer and twisted: the largest turn with the twist.
            assert_eq!(
                p.act(&pressed_with_twist(-0.03)).unwrap(),
                Action::wrapping(3 * PLUS_RZ + 2)
            );
            assert_eq!(
                p.act(&pressed_with_twist(0.03)).unwrap(),
                Action::wrapping(3 * MINUS_RZ + 2)
            );
            // A moment at the noise's level, or one in the air, turns nothing.
            for o in [
                pressed_with_twist(0.005),
                Observation {
                    wrench: [0.0, 0.0, 0.0, 0.0, 0.0, 0.03],
                    ..obs_at(0.0, 0.0, 0.0)
                },
            ] {
                let a = p.act(&o).unwrap();
                assert!(a.index() / 3 < PLUS_RZ, "{a:?}");
            }
        }
    }

    #[test]
    fn the_blind_spiral_ignores_where_the_hole_is() {
        let mut told = SpiralPolicy::with_plate_height(0.05);
        let mut blind = told.clone();
        told.reset(0);
        blind.reset(0);
        told.set_hole_estimate_error([2e-3, 0.0]);
        for k in 0..5 {
            let o = obs_at(0.0, 0.0, 0.0);
            assert_eq!(told.act(&o).unwrap(), blind.act(&o).unwrap(), "{k}");
        }
        assert_eq!(
            told.act(&obs_at(0.0, 0.0, 0.0)).unwrap(),
            translate(DOWN, 0)
        );
    }
}
