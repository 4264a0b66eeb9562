//! Core types of tenon, shared by the simulator, the task, the agent and the hardware drivers.
//!
//! Owns: [`Pose`] (rigid transforms, UR rotation vector and the paper's R-P-Y conversions),
//! [`Wrench`], the peg and hole descriptors of [`geometry`], the paper's 33-action table
//! ([`action`]) and a small portable seeded RNG ([`rng`]).
//!
//! Everything inside is SI (metres, radians, newtons). Millimetres and degrees appear only in the
//! `*_mm` / `*_deg` fields of the serde configuration structs, which convert into the SI
//! descriptors and validate them. Its only I/O is [`output`], the one way tenon's tools write a
//! result file, and [`input`], the one way they read a file they are given; [`check`] is the
//! one range checker of every configuration, and [`overrides`] the one way a settings file
//! changes only what it names.
//!
//! Frames are named in fields and variables: a pose called `base_from_tcp` maps points in the TCP
//! frame into the base frame (`p_in_base = base_from_tcp * p_in_tcp`).

pub mod action;
pub mod check;
pub mod error;
pub mod geometry;
pub mod image;
pub mod input;
pub mod output;
pub mod overrides;
pub mod pose;
pub mod rng;
pub mod wrench;

pub use action::{Action, ActionKind, Axis, NUM_ACTIONS};
pub use error::CoreError;
pub use geometry::{
    Chamfer, HoleDepth, HoleShape, HoleSpec, PegHole, PegShape, PegSpec, PegSymmetry,
};
pub use pose::Pose;
pub use rng::Rng;
pub use wrench::Wrench;

/// Re-exported linear algebra types, so downstream crates use the same nalgebra version.
pub use nalgebra::{Matrix3, Matrix6, UnitQuaternion, Vector3, Vector6};
