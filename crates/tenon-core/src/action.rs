//! The paper's 33 discrete actions (section 2.2.2, fig. 6), with stable indices.
//!
//! Eleven directions in the peg frame (origin at the peg's bottom centre, CBP): translate along
//! +x, -x, +y, -y and -z (never up: the peg only goes down), rotate about +x, -x, +y, -y, +z, -z;
//! each in three step lengths: translations 0.1 / 0.5 / 1 mm, rotations 0.05 / 0.08 / 0.1 deg.
//!
//! **Index layout (stable; checkpoints and logs rely on it):** `index = 3 * direction + size`,
//! with `size` 0, 1, 2 the small, medium and large step and `direction`:
//!
//! | direction | 0 | 1 | 2 | 3 | 4 | 5 | 6 | 7 | 8 | 9 | 10 |
//! |---|---|---|---|---|---|---|---|---|---|---|---|
//! | move | +x | -x | +y | -y | -z | +Rx | -Rx | +Ry | -Ry | +Rz | -Rz |
//!
//! So index 0 is +x 0.1 mm, 14 is -z 1 mm, 15 is +Rx 0.05 deg and 32 is -Rz 0.1 deg.

use crate::error::CoreError;
use serde::{Deserialize, Serialize};

/// Number of discrete actions.
pub const NUM_ACTIONS: usize = 33;

/// Translation step lengths, metres (0.1, 0.5, 1 mm).
pub const TRANSLATION_STEPS_M: [f64; 3] = [0.1e-3, 0.5e-3, 1.0e-3];

/// Rotation step lengths, degrees (0.05, 0.08, 0.1 deg); [`Action::kind`] gives them in radians.
pub const ROTATION_STEPS_DEG: [f64; 3] = [0.05, 0.08, 0.1];

/// An axis of the peg frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Axis {
    /// x axis.
    X,
    /// y axis.
    Y,
    /// z axis (along the peg, tip to top).
    Z,
}

impl Axis {
    /// Index 0, 1, 2.
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
}

/// What an action does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum ActionKind {
    /// Translate the peg along `axis` of its own frame by `distance_m` (signed, metres).
    Translate {
        /// Axis of the peg frame.
        axis: Axis,
        /// Signed distance, metres.
        distance_m: f64,
    },
    /// Rotate the peg about `axis` of its own frame, keeping CBP fixed, by `angle_rad` (signed).
    Rotate {
        /// Axis of the peg frame through CBP.
        axis: Axis,
        /// Signed angle, radians.
        angle_rad: f64,
    },
}

/// One of the 33 actions, by index. Serialised as its index; deserialising an index outside
/// `0..33` is an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "u8", into = "u8")]
pub struct Action(u8);

impl TryFrom<u8> for Action {
    type Error = CoreError;

    fn try_from(index: u8) -> Result<Self, CoreError> {
        Action::new(usize::from(index))
    }
}

impl From<Action> for u8 {
    fn from(a: Action) -> u8 {
        a.0
    }
}

/// Direction table, in index order: (is_rotation, axis, sign).
const DIRECTIONS: [(bool, Axis, f64); 11] = [
    (false, Axis::X, 1.0),
    (false, Axis::X, -1.0),
    (false, Axis::Y, 1.0),
    (false, Axis::Y, -1.0),
    (false, Axis::Z, -1.0),
    (true, Axis::X, 1.0),
    (true, Axis::X, -1.0),
    (true, Axis::Y, 1.0),
    (true, Axis::Y, -1.0),
    (true, Axis::Z, 1.0),
    (true, Axis::Z, -1.0),
];

const DIRECTION_NAMES: [&str; 11] = [
    "+x", "-x", "+y", "-y", "-z", "+Rx", "-Rx", "+Ry", "-Ry", "+Rz", "-Rz",
];

impl Action {
    /// The action with this index, or an error outside `0..33`.
    pub fn new(index: usize) -> Result<Self, CoreError> {
        if index < NUM_ACTIONS {
            Ok(Action(index as u8))
        } else {
            Err(CoreError::BadActionIndex(index))
        }
    }

    /// The action with index `index % 33`: infallible, for indices that are in range by
    /// construction (a draw below 33, an arg-max over 33 values).
    pub fn wrapping(index: usize) -> Self {
        Action((index % NUM_ACTIONS) as u8)
    }

    /// One of the 33 drawn uniformly from `rng` (one draw below 33): the random policy's,
    /// epsilon-greedy exploration's and a stall escape's move.
    pub fn uniform(rng: &mut crate::rng::Rng) -> Self {
        Self::wrapping(rng.below(NUM_ACTIONS as u64) as usize)
    }

    /// All 33 actions in index order.
    pub fn all() -> impl Iterator<Item = Action> {
        (0..NUM_ACTIONS as u8).map(Action)
    }

    /// The stable index.
    pub fn index(self) -> usize {
        usize::from(self.0)
    }

    /// Direction number 0..11 (see the module table).
    pub fn direction(self) -> usize {
        self.index() / 3
    }

    /// Step size 0 (small), 1 (medium), 2 (large).
    pub fn size(self) -> usize {
        self.index() % 3
    }

    /// What the action does, in SI units.
    pub fn kind(self) -> ActionKind {
        let (rotation, axis, sign) = DIRECTIONS[self.direction()];
        if rotation {
            ActionKind::Rotate {
                axis,
                angle_rad: sign * ROTATION_STEPS_DEG[self.size()].to_radians(),
            }
        } else {
            ActionKind::Translate {
                axis,
                distance_m: sign * TRANSLATION_STEPS_M[self.size()],
            }
        }
    }

    /// A short label such as `-z 1mm` or `+Rx 0.05deg`, for logs and tables.
    pub fn label(self) -> String {
        let name = DIRECTION_NAMES[self.direction()];
        match self.kind() {
            ActionKind::Translate { distance_m, .. } => {
                format!("{name} {}mm", distance_m.abs() * 1e3)
            }
            ActionKind::Rotate { angle_rad, .. } => {
                format!("{name} {}deg", angle_rad.abs().to_degrees())
            }
        }
    }
}

/// Whether two observed TCP poses (`[x, y, z]` in metres, then the rotation vector in radians)
/// are one place: every coordinate within half the smallest move (0.05 mm, 0.025 deg), so
/// that no single action leads from one to the other. A stall's loop
/// (`tenon_task::stall`) and self-imitation's loop erasure (`tenon_agent::replay`) both count
/// places this way.
pub fn same_place(a: &[f64; 6], b: &[f64; 6]) -> bool {
    let half_m = TRANSLATION_STEPS_M[0] / 2.0;
    let half_rad = ROTATION_STEPS_DEG[0].to_radians() / 2.0;
    (0..6).all(|k| (a[k] - b[k]).abs() < if k < 3 { half_m } else { half_rad })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn there_are_33_distinct_actions() {
        let kinds: Vec<ActionKind> = Action::all().map(Action::kind).collect();
        assert_eq!(kinds.len(), 33);
        for i in 0..33 {
            for j in 0..i {
                assert_ne!(kinds[i], kinds[j], "actions {i} and {j} are the same");
            }
        }
    }

    #[test]
    fn pinned_indices() {
        let t = |i: usize| Action::new(i).unwrap().kind();
        assert_eq!(
            t(0),
            ActionKind::Translate {
                axis: Axis::X,
                distance_m: 0.1e-3
            }
        );
        assert_eq!(
            t(5),
            ActionKind::Translate {
                axis: Axis::X,
                distance_m: -1.0e-3
            }
        );
        assert_eq!(
            t(12),
            ActionKind::Translate {
                axis: Axis::Z,
                distance_m: -0.1e-3
            }
        );
        assert_eq!(
            t(14),
            ActionKind::Translate {
                axis: Axis::Z,
                distance_m: -1.0e-3
            }
        );
        assert_eq!(
            t(15),
            ActionKind::Rotate {
                axis: Axis::X,
                angle_rad: 0.05f64.to_radians()
            }
        );
        assert_eq!(
            t(25),
            ActionKind::Rotate {
                axis: Axis::Y,
                angle_rad: -0.08f64.to_radians()
            }
        );
        assert_eq!(
            t(32),
            ActionKind::Rotate {
                axis: Axis::Z,
                angle_rad: -0.1f64.to_radians()
            }
        );
        assert_eq!(Action::new(14).unwrap().label(), "-z 1mm");
        assert_eq!(Action::new(15).unwrap().label(), "+Rx 0.05deg");
    }

    #[test]
    fn one_place_is_closer_than_the_smallest_move() {
        let origin = [0.0; 6];
        for a in Action::all() {
            let mut moved = origin;
            match a.kind() {
                ActionKind::Translate { axis, distance_m } => moved[axis.index()] = distance_m,
                ActionKind::Rotate { axis, angle_rad } => moved[3 + axis.index()] = angle_rad,
            }
            assert!(!same_place(&origin, &moved), "{} stays in place", a.label());
            if a.size() == 0 {
                let short = moved.map(|v| v * 0.4);
                assert!(same_place(&origin, &short), "0.4 of {}", a.label());
            }
        }
    }

    #[test]
    fn no_action_moves_up() {
        for a in Action::all() {
            if let ActionKind::Translate {
                axis: Axis::Z,
                distance_m,
            } = a.kind()
            {
                assert!(distance_m < 0.0);
            }
        }
    }

    #[test]
    fn out_of_range_index_is_an_error() {
        assert_eq!(Action::new(33), Err(CoreError::BadActionIndex(33)));
    }
}
