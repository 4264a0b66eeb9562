//! Running episodes: one policy on one environment, episode by episode ([`run_episodes_into`]),
//! or a row's episodes spread over threads with the same records to the bit
//! ([`run_episodes_parallel`]). What a run records is an [`EpisodeRecord`] per episode and,
//! when asked, a [`StepTrace`] per step; [`watch_episode`] plays one episode of a row again,
//! as the row's run played it, showing each step to a watcher.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};

use serde::{Deserialize, Serialize};

use tenon_core::Action;

use crate::cell::Cell;
use crate::env::{Observation, PegInHoleEnv, StepResult, TaskGeometry};
use crate::error::TaskError;
use crate::policy::Policy;

/// One evaluated episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Row of the table it belongs to (`FT`, `RT`, ...).
    pub row: String,
    /// Policy name.
    pub policy: String,
    /// Episode number within the row.
    pub episode: u32,
    /// Seed of the episode's start and noise.
    pub seed: u64,
    /// Steps taken.
    pub steps: u32,
    /// Sum of rewards.
    pub reward: f64,
    /// Reached the success depth.
    pub success: bool,
    /// Ended by ten Dangerous readings in a row.
    pub aborted: bool,
    /// Ended by the step limit.
    pub truncated: bool,
    /// Retreats to the Latest Safe Pose over the episode.
    pub retreats: u32,
    /// Distance of the peg's bottom centre from the estimated hole centre at the end, mm.
    pub final_offset_mm: f64,
    /// Stall escapes over the episode ([`Policy::escapes`]): each a few random moves, taken
    /// because the policy had stopped moving. 0 in records written before the count.
    #[serde(default)]
    pub escapes: u32,
}

/// One step of an evaluated episode, for traces and plots (the paper's fig. 12 plots the F/T
/// reading of such traces against the TCS zones).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepTrace {
    /// Row of the table.
    pub row: String,
    /// Episode number within the row.
    pub episode: u32,
    /// Step number, from 1.
    pub step: u32,
    /// The action's index (see `tenon_core::action`).
    pub action: usize,
    /// The step's reward.
    pub reward: f64,
    /// Level of the step's last F/T reading.
    pub tcs_level: crate::tcs::Level,
    /// Retreats during the step.
    pub retreats: u32,
    /// Observation after the step: pose (m, rad) and wrench (N, N m), as the agent sees them.
    pub pose: [f64; 6],
    /// `[Fx, Fy, Fz, Mx, My, Mz]`, start value subtracted.
    pub wrench: [f64; 6],
}

/// One moment of an episode as a recording sees it ([`Hooks::on_step`]): after the reset
/// (`step` `None`) or after a step, with what the policy chose by and what the cell shows
/// beyond the observation.
pub struct StepView<'a> {
    /// Row of the table.
    pub row: &'a str,
    /// Episode number within the row.
    pub episode: u32,
    /// The episode's seed.
    pub seed: u64,
    /// The observation the reset or the step gave.
    pub observation: &'a Observation,
    /// The step's action and result; `None` after the reset.
    pub step: Option<(Action, &'a StepResult)>,
    /// The values the policy chose the step's action by ([`Policy::values`]).
    pub values: Option<&'a [f32]>,
    /// The episode's AASM turn of the wrist, radians (0 without AASM).
    pub aasm_turn_rad: f64,
    /// The true (on a cell, the taught) hole's frame in the frame the pose is observed in
    /// ([`PegInHoleEnv::observed_from_hole`]).
    pub observed_from_hole: tenon_core::Pose,
    /// The camera's whole frame ([`Cell::full_frame`]).
    pub frame: Option<crate::cell::FullFrame>,
    /// Simulator truth ([`Cell::truth`]).
    pub truth: Option<crate::cell::SimTruth>,
}

/// What [`Hooks::on_step`] is called with.
pub type OnStep<'a> = &'a mut dyn FnMut(&StepView<'_>);

impl<'a> StepView<'a> {
    /// The view of `env` as a reset (`step` `None`) or a step of episode `(row, episode,
    /// seed)` left it, `observation` what it gave; `values` those the step's action was
    /// chosen by.
    pub fn of<C: Cell>(
        env: &PegInHoleEnv<C>,
        (row, episode, seed): (&'a str, u32, u64),
        observation: &'a Observation,
        step: Option<(Action, &'a StepResult)>,
        values: Option<&'a [f32]>,
    ) -> Self {
        Self {
            row,
            episode,
            seed,
            observation,
            step,
            values,
            aasm_turn_rad: env.aasm_turn_rad(),
            observed_from_hole: env.observed_from_hole(),
            frame: env.cell().full_frame(),
            truth: env.cell().truth(),
        }
    }
}

/// Runs `episodes` episodes of `policy`; episode `i` uses seed `seed + i`.
pub fn run_episodes<C: Cell>(
    env: &mut PegInHoleEnv<C>,
    policy: &mut dyn Policy,
    row: &str,
    episodes: u32,
    seed: u64,
) -> Result<Vec<EpisodeRecord>, TaskError>
where
    TaskError: From<C::Error>,
{
    let mut out = Vec::with_capacity(episodes.min(1 << 16) as usize);
    run_episodes_into(env, policy, row, episodes, seed, Hooks::default(), &mut out)?;
    Ok(out)
}

/// What a caller may hook into a run of episodes ([`run_episodes_into`]).
#[derive(Default)]
pub struct Hooks<'a> {
    /// Every step is appended here.
    pub traces: Option<&'a mut Vec<StepTrace>>,
    /// Checked before every step: when set, the episode in progress is abandoned and the run
    /// ends with [`TaskError::Interrupted`].
    pub stop: Option<&'a AtomicBool>,
    /// Called with each finished episode (a progress display).
    pub on_episode: Option<&'a mut dyn FnMut(&EpisodeRecord)>,
    /// An episode is cut after this many steps, as a truncation (a greedy policy can stall
    /// far inside the environment's own limit); `None` leaves only the environment's.
    pub max_steps: Option<u32>,
    /// Called after every reset and every step (a recording); `None` builds no
    /// [`StepView`] at all.
    pub on_step: Option<OnStep<'a>>,
}

/// [`run_episodes`] with [`Hooks`], pushing each finished episode onto `out` as it
/// ends: after an error or a stop, the finished episodes are already in `out` (a robot run
/// keeps what it measured).
pub fn run_episodes_into<C: Cell>(
    env: &mut PegInHoleEnv<C>,
    policy: &mut dyn Policy,
    row: &str,
    episodes: u32,
    seed: u64,
    hooks: Hooks<'_>,
    out: &mut Vec<EpisodeRecord>,
) -> Result<(), TaskError>
where
    TaskError: From<C::Error>,
{
    let Hooks {
        mut traces,
        stop,
        mut on_episode,
        max_steps,
        mut on_step,
    } = hooks;
    let stopped = || stop.is_some_and(|s| s.load(Ordering::Relaxed));
    for episode in 0..episodes {
        if stopped() {
            return Err(TaskError::Interrupted);
        }
        let s = seed.wrapping_add(u64::from(episode));
        let mut trace =
            |_: &PegInHoleEnv<C>, _: &Observation, step: Option<(Action, &StepResult)>| {
                if let (Some(t), Some((action, r))) = (traces.as_deref_mut(), step) {
                    t.push(StepTrace {
                        row: row.to_owned(),
                        episode,
                        step: r.info.steps,
                        action: action.index(),
                        reward: r.reward,
                        tcs_level: r.info.tcs_level,
                        retreats: r.info.retreats,
                        pose: r.observation.pose,
                        wrench: r.observation.wrench,
                    });
                }
            };
        let rec = play_episode(
            env,
            policy,
            (row, episode, s),
            &stopped,
            max_steps,
            &mut trace,
            on_step.as_deref_mut().map(|f| f as OnStep<'_>),
        )?;
        if let Some(f) = on_episode.as_deref_mut() {
            f(&rec);
        }
        out.push(rec);
    }
    Ok(())
}

/// What [`watch_episode`] calls after the reset (`None`) and after each step (the action and
/// its result), with the environment as the step left it and the observation it gave.
pub type Watch<'a, C> =
    &'a mut dyn FnMut(&PegInHoleEnv<C>, &Observation, Option<(Action, &StepResult)>);

/// One episode, `(row, episode number, seed)`: reset, then the policy's actions until the
/// episode ends or `max_steps`; `watch` sees every step.
fn play_episode<C: Cell>(
    env: &mut PegInHoleEnv<C>,
    policy: &mut dyn Policy,
    (row, episode, s): (&str, u32, u64),
    stopped: &dyn Fn() -> bool,
    max_steps: Option<u32>,
    watch: Watch<'_, C>,
    mut on_step: Option<OnStep<'_>>,
) -> Result<EpisodeRecord, TaskError>
where
    TaskError: From<C::Error>,
{
    let mut obs = env.reset(s)?;
    policy.reset(s);
    policy.set_hole_estimate_error(env.hole_estimate_error_m());
    policy.set_camera(env.cell().crop_rays().as_ref());
    watch(env, &obs, None);
    if let Some(f) = on_step.as_deref_mut() {
        f(&StepView::of(env, (row, episode, s), &obs, None, None));
    }
    let mut rec = EpisodeRecord {
        row: row.to_owned(),
        policy: policy.name(),
        episode,
        seed: s,
        steps: 0,
        reward: 0.0,
        success: false,
        aborted: false,
        truncated: false,
        retreats: 0,
        final_offset_mm: 0.0,
        escapes: 0,
    };
    loop {
        if stopped() {
            return Err(TaskError::Interrupted);
        }
        let action = policy.act(&obs)?;
        let r = env.step(action)?;
        watch(env, &r.observation, Some((action, &r)));
        if let Some(f) = on_step.as_deref_mut() {
            let view = StepView::of(
                env,
                (row, episode, s),
                &r.observation,
                Some((action, &r)),
                policy.values(),
            );
            f(&view);
        }
        rec.steps = r.info.steps;
        rec.reward += r.reward;
        rec.retreats += r.info.retreats;
        rec.final_offset_mm = r.info.offset_m * 1e3;
        obs = r.observation;
        let cut = max_steps.is_some_and(|m| r.info.steps >= m);
        if r.terminated || r.truncated || cut {
            rec.success = r.info.success;
            rec.aborted = r.info.aborted;
            rec.truncated = r.truncated || (cut && !r.terminated);
            rec.escapes = policy.escapes();
            return Ok(rec);
        }
    }
}

/// Episode `episode` of a row whose first episode has seed `row_seed`, exactly as a run of
/// the row plays it ([`run_episodes_parallel`], any number of threads), on a fresh `env` of
/// the row; `watch` sees the reset and every step. What `tenon replay` draws.
pub fn watch_episode<C: Cell>(
    env: &mut PegInHoleEnv<C>,
    policy: &mut dyn Policy,
    (row, episode, row_seed): (&str, u32, u64),
    watch: Watch<'_, C>,
) -> Result<EpisodeRecord, TaskError>
where
    TaskError: From<C::Error>,
{
    if episode != 0 {
        // Tare as the serial run did, on the row's first episode.
        env.reset(row_seed)?;
    }
    let s = row_seed.wrapping_add(u64::from(episode));
    play_episode(env, policy, (row, episode, s), &|| false, None, watch, None)
}

/// Builds an environment for a row's episodes, on any thread.
pub type MakeEnv<'a, C> = &'a (dyn Fn() -> Result<PegInHoleEnv<C>, TaskError> + Sync);

/// Builds a policy for a row's task geometry, on any thread (a parallel run builds one per
/// worker).
pub type MakePolicy<'a> = &'a (dyn Fn(&TaskGeometry) -> Box<dyn Policy> + Sync);

/// [`run_episodes`] on `jobs` threads, each with its own environment from `make_env` and its
/// own policy from `make_policy`, taking the next episode as it finishes one. Every episode is
/// a function of its seed alone (the simulated cell is built anew from it), so the records, and
/// the traces when `traces` is given, are those of a serial run, in episode order, to the bit:
/// only `on_episode` sees them in the order they finish. One thing an environment keeps across
/// episodes is the F/T tare of its first reset (`TareMode::Once`, as the paper's F_start); a
/// worker that does not start with the first episode resets on that episode's seed first, so
/// that it tares as the serial run did. `jobs` of 1 (or 0) is [`run_episodes_into`] itself, and
/// so is a run with `on_step` (a recording sees the steps in order, on one thread). The first
/// error, by episode, is returned once every worker has stopped.
#[allow(clippy::too_many_arguments)]
pub fn run_episodes_parallel<C: Cell>(
    make_env: MakeEnv<'_, C>,
    make_policy: MakePolicy<'_>,
    row: &str,
    episodes: u32,
    seed: u64,
    jobs: usize,
    traces: Option<&mut Vec<StepTrace>>,
    on_episode: &mut dyn FnMut(&EpisodeRecord),
    on_step: Option<OnStep<'_>>,
) -> Result<Vec<EpisodeRecord>, TaskError>
where
    TaskError: From<C::Error>,
{
    let jobs = if on_step.is_some() {
        1
    } else {
        jobs.clamp(1, episodes.max(1) as usize)
    };
    let mut out = Vec::with_capacity(episodes.min(1 << 16) as usize);
    if jobs == 1 {
        let mut env = make_env()?;
        let mut policy = make_policy(env.geometry());
        let hooks = Hooks {
            traces,
            stop: None,
            on_episode: Some(on_episode),
            max_steps: None,
            on_step: on_step.map(|f| f as OnStep<'_>),
        };
        run_episodes_into(
            &mut env,
            policy.as_mut(),
            row,
            episodes,
            seed,
            hooks,
            &mut out,
        )?;
        return Ok(out);
    }
    let pool = Pool {
        make_env,
        make_policy,
        row,
        episodes,
        seed,
        with_traces: traces.is_some(),
        next: AtomicU32::new(0),
        failed: AtomicBool::new(false),
    };
    let (tx, rx) = std::sync::mpsc::channel::<Done>();
    let mut slots: Vec<Option<(EpisodeRecord, Vec<StepTrace>)>> = vec![None; episodes as usize];
    let mut first_error: Option<(u32, TaskError)> = None;
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            let tx = tx.clone();
            let pool = &pool;
            scope.spawn(move || pool.work(&tx));
        }
        drop(tx);
        for (i, result) in rx {
            match result {
                Ok((rec, tr)) => {
                    on_episode(&rec);
                    slots[i as usize] = Some((rec, tr));
                }
                Err(e) => {
                    if first_error.as_ref().is_none_or(|(j, _)| i < *j) {
                        first_error = Some((i, e));
                    }
                }
            }
        }
    });
    if let Some((_, e)) = first_error {
        return Err(e);
    }
    let mut traces = traces;
    for (rec, tr) in slots.into_iter().flatten() {
        if let Some(t) = traces.as_deref_mut() {
            t.extend(tr);
        }
        out.push(rec);
    }
    Ok(out)
}

/// A finished episode of a parallel run, by its number.
type Done = (u32, Result<(EpisodeRecord, Vec<StepTrace>), TaskError>);

/// What the workers of [`run_episodes_parallel`] share: how to build an environment and a
/// policy, the next episode to take, and whether one has failed.
struct Pool<'a, C: Cell> {
    make_env: MakeEnv<'a, C>,
    make_policy: MakePolicy<'a>,
    row: &'a str,
    episodes: u32,
    seed: u64,
    with_traces: bool,
    next: AtomicU32,
    failed: AtomicBool,
}

impl<C: Cell> Pool<'_, C>
where
    TaskError: From<C::Error>,
{
    /// One worker: takes the next episode until none is left or one has failed, sending each.
    fn work(&self, tx: &std::sync::mpsc::Sender<Done>) {
        let mut worker = None;
        loop {
            if self.failed.load(Ordering::Relaxed) {
                return;
            }
            let i = self.next.fetch_add(1, Ordering::Relaxed);
            if i >= self.episodes {
                return;
            }
            let result = self.episode(&mut worker, i);
            if result.is_err() {
                self.failed.store(true, Ordering::Relaxed);
            }
            if tx.send((i, result)).is_err() {
                return;
            }
        }
    }

    /// Episode `i` on the worker's environment and policy, built on its first episode.
    fn episode(
        &self,
        worker: &mut Option<(PegInHoleEnv<C>, Box<dyn Policy>)>,
        i: u32,
    ) -> Result<(EpisodeRecord, Vec<StepTrace>), TaskError> {
        if worker.is_none() {
            let mut env = (self.make_env)()?;
            if i != 0 {
                // Tare as the serial run did, on the row's first episode.
                env.reset(self.seed)?;
            }
            let policy = (self.make_policy)(env.geometry());
            *worker = Some((env, policy));
        }
        let Some((env, policy)) = worker.as_mut() else {
            return Err(TaskError::NotRunning);
        };
        let mut rec = Vec::with_capacity(1);
        let mut tr = Vec::new();
        let hooks = Hooks {
            traces: self.with_traces.then_some(&mut tr),
            ..Hooks::default()
        };
        let s = self.seed.wrapping_add(u64::from(i));
        run_episodes_into(env, policy.as_mut(), self.row, 1, s, hooks, &mut rec)?;
        let mut rec = rec.pop().ok_or(TaskError::NotRunning)?;
        rec.episode = i;
        for t in &mut tr {
            t.episode = i;
        }
        Ok((rec, tr))
    }
}
