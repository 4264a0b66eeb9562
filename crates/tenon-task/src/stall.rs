//! Getting a deterministic policy out of a stall ([`StallEscape`], [`Escaping`]).
//!
//! A greedy agent is a function of what it observes. Where two moves undo each other (+y, then
//! -y) or a move changes nothing (the peg pushed against the plate, a turn the TCS refuses),
//! it sees the same thing again and picks the same moves again: it stays there until the
//! episode's step limit, which on a robot is minutes of its time. During training the agent's
//! exploring steps shake it out of such places; measured on the composite realistic cell, the
//! README agent inserts 206 of 248 rectangular pegs acting greedily and 277 of 301 with 5%
//! random moves, and most greedy failures are such stalls (docs/evaluation.md, "How an agent
//! acts").
//!
//! [`Escaping`] wraps a policy and watches only what it is given (the observation's TCP pose
//! relative to the estimate, and its force): when a window of steps has moved the TCP less
//! than a small span along every axis and about every axis, or has gone round a loop of a few
//! places (+x 0.5 mm, -x 0.5 mm: wider than the spans), it takes a few random moves, drawn as the
//! trainer's exploration draws them (uniform over the 33 actions, from a stream of the
//! episode's seed), and then lets the policy act again with the window started anew. A policy
//! that keeps making progress is never touched; nothing about the hole is read.
//!
//! Written by hand: a ring of poses and a handful of draws.

use serde::{Deserialize, Serialize};
use tenon_core::action::same_place;
use tenon_core::check::{Limit, check_all};
use tenon_core::image::CropRays;
use tenon_core::{Action, Rng};

use crate::env::Observation;
use crate::error::TaskError;
use crate::policy::Policy;

/// When a policy counts as stalled, and what it does then.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StallEscape {
    /// Steps a stall is judged over. Default 50: far longer than any purposeful phase
    /// (the smallest move, 0.1 mm or 0.05 deg, covers the spans below in a few steps).
    pub window_steps: u32,
    /// A window is a stall when the TCP's x, y and z each stayed within this span, mm.
    /// Default 0.3.
    pub span_mm: f64,
    /// ... and its rotation vector's components each within this span, deg. Default 0.3.
    pub span_deg: f64,
    /// A window is also a stall when its steps fall in at most this many places, however
    /// far apart those are: the policy going round a loop, such as +x 0.5 mm then -x 0.5 mm
    /// in the air, which the spans above miss. Two steps are one place when their poses are
    /// within half the smallest move of each other ([`same_place`]) and their forces within
    /// `place_force_n`: a peg wiggling in a jam while the force on it relaxes, and sinking
    /// as it does, is making progress. Default 4; 0 turns this test off.
    pub places: u32,
    /// ... and each force component within this, N. Default 0.5 (several times an F/T
    /// sensor's noise).
    pub place_force_n: f64,
    /// Random moves taken once stalled, before the policy acts again. Default 5.
    pub moves: u32,
}

impl Default for StallEscape {
    fn default() -> Self {
        Self {
            window_steps: 50,
            span_mm: 0.3,
            span_deg: 0.3,
            places: 4,
            place_force_n: 0.5,
            moves: 5,
        }
    }
}

impl StallEscape {
    /// Checks the values.
    pub fn validate(&self) -> Result<(), TaskError> {
        check_all(&[
            (
                "stall_escape.window_steps",
                f64::from(self.window_steps),
                Limit::closed(2.0, 100_000.0, "steps", "a window of at least two poses"),
            ),
            (
                "stall_escape.span_mm",
                self.span_mm,
                Limit::closed(0.0, 10.0, "mm", "a span within the 10 mm start zone"),
            ),
            (
                "stall_escape.span_deg",
                self.span_deg,
                Limit::closed(0.0, 10.0, "deg", "a span of a few degrees at most"),
            ),
            (
                "stall_escape.places",
                f64::from(self.places),
                Limit::closed(
                    0.0,
                    f64::from(self.window_steps),
                    "places",
                    "0 (off) up to the window's steps",
                ),
            ),
            (
                "stall_escape.place_force_n",
                self.place_force_n,
                Limit::above(0.0, 100.0, "N", "a force tolerance above zero"),
            ),
            (
                "stall_escape.moves",
                f64::from(self.moves),
                Limit::closed(1.0, 1000.0, "moves", "at least one random move"),
            ),
        ])
        .map_err(TaskError::from)
    }
}

/// A policy that takes [`StallEscape`]'s random moves whenever it stalls.
pub struct Escaping<P> {
    inner: P,
    cfg: StallEscape,
    rng: Rng,
    /// The last `window_steps` poses and forces, oldest first.
    window: std::collections::VecDeque<([f64; 6], [f64; 3])>,
    /// Random moves left of the escape in progress.
    left: u32,
    /// Escapes taken this episode.
    escapes: u32,
    /// Whether the last action was a random move.
    last_random: bool,
}

impl<P> std::fmt::Debug for Escaping<P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Escaping")
            .field("cfg", &self.cfg)
            .field("window", &self.window.len())
            .field("left", &self.left)
            .field("escapes", &self.escapes)
            .finish_non_exhaustive()
    }
}

impl<P: Policy> Escaping<P> {
    /// `inner`, escaping its stalls as `cfg` says (checked).
    pub fn new(inner: P, cfg: StallEscape) -> Result<Self, TaskError> {
        cfg.validate()?;
        Ok(Self {
            inner,
            cfg,
            rng: Rng::seed_from_u64(0),
            window: std::collections::VecDeque::with_capacity(cfg.window_steps as usize),
            left: 0,
            escapes: 0,
            last_random: false,
        })
    }

    /// Whether the window is full and spans less than the stall's spans on every axis.
    fn stalled(&self) -> bool {
        if self.window.len() < self.cfg.window_steps as usize {
            return false;
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 6], [f64::NEG_INFINITY; 6]);
        for (pose, _) in &self.window {
            for k in 0..6 {
                lo[k] = lo[k].min(pose[k]);
                hi[k] = hi[k].max(pose[k]);
            }
        }
        let (span_m, span_rad) = (self.cfg.span_mm * 1e-3, self.cfg.span_deg.to_radians());
        (0..6).all(|k| hi[k] - lo[k] < if k < 3 { span_m } else { span_rad }) || self.looping()
    }

    /// Whether the window's steps fall in at most `places` places. Each step joins the first
    /// place found that it is one place with, or starts one: at most `places + 1`
    /// comparisons a step, a window at most.
    fn looping(&self) -> bool {
        let most = self.cfg.places as usize;
        if most == 0 {
            return false;
        }
        let tol_n = self.cfg.place_force_n;
        let one = |a: &([f64; 6], [f64; 3]), b: &([f64; 6], [f64; 3])| {
            same_place(&a.0, &b.0) && (0..3).all(|k| (a.1[k] - b.1[k]).abs() < tol_n)
        };
        let mut places: Vec<&([f64; 6], [f64; 3])> = Vec::with_capacity(most + 1);
        for step in &self.window {
            if !places.iter().any(|p| one(p, step)) {
                places.push(step);
                if places.len() > most {
                    return false;
                }
            }
        }
        true
    }
}

impl<P: Policy> Policy for Escaping<P> {
    fn reset(&mut self, seed: u64) {
        self.inner.reset(seed);
        self.rng = Rng::derive(seed, "stall-escape");
        self.window.clear();
        self.left = 0;
        self.escapes = 0;
        self.last_random = false;
    }

    fn act(&mut self, observation: &Observation) -> Result<Action, TaskError> {
        if self.window.len() == self.cfg.window_steps as usize {
            self.window.pop_front();
        }
        let w = &observation.wrench;
        self.window
            .push_back((observation.pose, [w[0], w[1], w[2]]));
        if self.left == 0 && self.stalled() {
            self.left = self.cfg.moves;
            self.escapes += 1;
        }
        self.last_random = self.left > 0;
        if self.left > 0 {
            self.left -= 1;
            if self.left == 0 {
                // The policy acts again, judged on a window of its own moves.
                self.window.clear();
            }
            return Ok(Action::uniform(&mut self.rng));
        }
        self.inner.act(observation)
    }

    fn name(&self) -> String {
        self.inner.name()
    }

    fn set_hole_estimate_error(&mut self, error_m: [f64; 2]) {
        self.inner.set_hole_estimate_error(error_m);
    }

    fn set_camera(&mut self, rays: Option<&CropRays>) {
        self.inner.set_camera(rays);
    }

    fn values(&self) -> Option<&[f32]> {
        // A random move was not chosen by the values: none then.
        if self.last_random {
            None
        } else {
            self.inner.values()
        }
    }

    fn escapes(&self) -> u32 {
        self.escapes
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tenon_core::NUM_ACTIONS;

    /// Alternates two actions and counts what it was asked.
    struct Dither {
        acts: u32,
        values: Vec<f32>,
    }

    impl Policy for Dither {
        fn reset(&mut self, _seed: u64) {
            self.acts = 0;
        }
        fn act(&mut self, _: &Observation) -> Result<Action, TaskError> {
            self.acts += 1;
            Ok(Action::wrapping(if self.acts.is_multiple_of(2) {
                6
            } else {
                9
            }))
        }
        fn name(&self) -> String {
            "dither".into()
        }
        fn values(&self) -> Option<&[f32]> {
            Some(&self.values)
        }
    }

    fn dither() -> Dither {
        Dither {
            acts: 0,
            values: vec![1.0; NUM_ACTIONS],
        }
    }

    fn at(pose: [f64; 6]) -> Observation {
        Observation {
            image: None,
            pose,
            wrench: [0.0; 6],
        }
    }

    /// Actions and whether each had values, for `steps` steps of poses from `pose_at` and
    /// no force.
    fn run(
        p: &mut Escaping<Dither>,
        seed: u64,
        steps: usize,
        pose_at: impl Fn(usize) -> [f64; 6],
    ) -> Vec<(usize, bool)> {
        run_with(p, seed, steps, |t| at(pose_at(t)))
    }

    /// As [`run`], of whole observations.
    fn run_with(
        p: &mut Escaping<Dither>,
        seed: u64,
        steps: usize,
        obs_at: impl Fn(usize) -> Observation,
    ) -> Vec<(usize, bool)> {
        p.reset(seed);
        (0..steps)
            .map(|t| {
                let a = p.act(&obs_at(t)).unwrap();
                (a.index(), p.values().is_some())
            })
            .collect()
    }

    /// Two poses 0.1 mm apart, in turn: what a +y/-y dither shows.
    fn dithering(t: usize) -> [f64; 6] {
        [1e-3, 2e-3 + 1e-4 * (t % 2) as f64, 40e-3, 0.0, 0.0, 0.0]
    }

    #[test]
    fn a_dither_gets_random_moves_after_a_window_and_then_the_policy_again() {
        let cfg = StallEscape::default();
        let mut p = Escaping::new(dither(), cfg).unwrap();
        let w = cfg.window_steps as usize;
        let m = cfg.moves as usize;
        let out = run(&mut p, 7, 2 * (w + m), dithering);
        // The policy's own moves until the window is full...
        assert!(out[..w - 1].iter().all(|&(a, v)| (a == 9 || a == 6) && v));
        // ...then `moves` random ones, without values...
        let random = &out[w - 1..w - 1 + m];
        assert!(random.iter().all(|&(_, v)| !v), "{random:?}");
        assert!(
            random.iter().any(|&(a, _)| a != 6 && a != 9),
            "five uniform draws all being the policy's two: {random:?}"
        );
        // ...then the policy on a fresh window, and a second escape once it is full again.
        let again = w - 1 + m;
        assert!(out[again..again + w - 1].iter().all(|&(_, v)| v));
        assert!(!out[again + w - 1].1);
        assert_eq!(p.escapes(), 2);
        // Two windows of its own moves, and the two steps after the second escape.
        assert_eq!(p.inner.acts as usize, 2 * w);
    }

    /// Poses by step, and how many places they fall in.
    type Loop = (Box<dyn Fn(usize) -> [f64; 6]>, usize);

    #[test]
    fn a_loop_wider_than_the_spans_is_a_stall_by_its_places() {
        // +x 0.5 mm, -x 0.5 mm (a span of 0.5 mm, over the 0.3), and a 1 mm square.
        let loops: [Loop; 2] = [
            (
                Box::new(|t| [5e-4 * (t % 2) as f64, 3e-3, 41e-3, 0.0, 0.0, 0.0]),
                2,
            ),
            (
                Box::new(|t| {
                    let (x, y) = [(0.0, 0.0), (1e-3, 0.0), (1e-3, 1e-3), (0.0, 1e-3)][t % 4];
                    [x, y, 41e-3, 0.0, 0.0, 0.0]
                }),
                4,
            ),
        ];
        let w = StallEscape::default().window_steps as usize;
        for (k, (pose_at, places)) in loops.iter().enumerate() {
            let mut p = Escaping::new(dither(), StallEscape::default()).unwrap();
            let out = run(&mut p, 7, w, pose_at);
            assert!(out[..w - 1].iter().all(|&(_, v)| v), "loop {k}");
            assert!(!out[w - 1].1, "loop {k}: no escape once the window is full");
            assert_eq!(p.escapes(), 1, "loop {k}");
            // One place fewer than the loop has is not a stall, nor is the test turned off.
            for fewer in [*places as u32 - 1, 0] {
                let cfg = StallEscape {
                    places: fewer,
                    ..StallEscape::default()
                };
                let mut p = Escaping::new(dither(), cfg).unwrap();
                run(&mut p, 7, 5 * w, pose_at);
                assert_eq!(p.escapes(), 0, "loop {k} with {fewer} places");
            }
        }
    }

    #[test]
    fn a_wiggle_in_a_jam_whose_force_relaxes_is_progress() {
        // +Rz/-Rz 0.1 deg in turn, pressed into a jam: the force eases by 0.05 N a step
        // from 2.5 N, and once it has (every 40 steps) a -z 1 mm move goes through and
        // presses again. Two poses a level; the force makes them many places.
        let jam = |t: usize| {
            let (level, since) = (t / 40, t % 40);
            let rz = if t.is_multiple_of(2) { -0.3f64 } else { -0.4 }.to_radians();
            let mut o = at([2.7e-3, -1.6e-3, 36e-3 - 1e-3 * level as f64, 0.0, 0.0, rz]);
            o.wrench[2] = -2.5 + 0.05 * since as f64;
            o
        };
        let mut p = Escaping::new(dither(), StallEscape::default()).unwrap();
        let out = run_with(&mut p, 7, 400, jam);
        assert!(out.iter().all(|&(_, v)| v));
        assert_eq!(p.escapes(), 0);
        // Were the force the same at every step, the same poses would be a loop (of four
        // places a window: the spans miss it, for the 1 mm sinks).
        let stuck = |t: usize| {
            let mut o = jam(t);
            o.wrench[2] = -2.5;
            o
        };
        let mut p = Escaping::new(dither(), StallEscape::default()).unwrap();
        run_with(&mut p, 7, 400, stuck);
        assert!(p.escapes() > 0);
    }

    #[test]
    fn progress_along_any_axis_is_never_a_stall() {
        let cfg = StallEscape::default();
        let steady: [Box<dyn Fn(usize) -> [f64; 6]>; 3] = [
            // 0.1 mm down a step (into the hole), dithering sideways.
            Box::new(|t| {
                let mut p = dithering(t);
                p[2] -= 1e-4 * t as f64 / 10.0;
                p
            }),
            // A turn of 0.05 deg a step about z, in place.
            Box::new(|t| [0.0, 0.0, 40e-3, 0.0, 0.0, (0.05 * t as f64).to_radians()]),
            // 0.1 mm along x every third step.
            Box::new(|t| [1e-4 * (t / 3) as f64, 0.0, 40e-3, 0.0, 0.0, 0.0]),
        ];
        for (k, pose_at) in steady.iter().enumerate() {
            let mut p = Escaping::new(dither(), cfg).unwrap();
            let out = run(&mut p, 7, 1000, pose_at);
            assert!(out.iter().all(|&(_, v)| v), "motion {k}");
            assert_eq!(p.escapes(), 0, "motion {k}");
        }
    }

    #[test]
    fn the_random_moves_are_the_episode_seeds() {
        let mut a = Escaping::new(dither(), StallEscape::default()).unwrap();
        let mut b = Escaping::new(dither(), StallEscape::default()).unwrap();
        let first = run(&mut a, 11, 300, dithering);
        assert_eq!(first, run(&mut b, 11, 300, dithering));
        // A reset starts the episode's stream and window anew.
        assert_eq!(first, run(&mut a, 11, 300, dithering));
        assert_ne!(first, run(&mut b, 12, 300, dithering));
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        for (cfg, field) in [
            (
                StallEscape {
                    window_steps: 1,
                    ..StallEscape::default()
                },
                "window_steps",
            ),
            (
                StallEscape {
                    span_mm: f64::NAN,
                    ..StallEscape::default()
                },
                "span_mm",
            ),
            (
                StallEscape {
                    span_deg: -0.1,
                    ..StallEscape::default()
                },
                "span_deg",
            ),
            (
                StallEscape {
                    moves: 0,
                    ..StallEscape::default()
                },
                "moves",
            ),
            (
                StallEscape {
                    places: 51,
                    ..StallEscape::default()
                },
                "places",
            ),
            (
                StallEscape {
                    place_force_n: 0.0,
                    ..StallEscape::default()
                },
                "place_force_n",
            ),
        ] {
            let e = Escaping::new(dither(), cfg).unwrap_err();
            let text = tenon_core::error::chain(&e);
            assert!(text.contains(field), "{field}: {text}");
        }
    }
}
