//! Resuming a run: [`SavedRun`] reads the checkpoint and checks it against the run folder's
//! configuration; [`Trainer::resume_with_learner`] checks the experience log against the
//! checkpoint (its run id, its length, the digest of the records the checkpoint covers) before
//! it changes anything, then refills the replay from the log and rebuilds or cuts the episode
//! in progress.

use std::path::{Path, PathBuf};

use tenon_task::cell::Cell;
use tenon_task::{Observation, PegInHoleEnv, Policy, SpiralPolicy, TaskError};

use super::{
    CHECKPOINT, CONFIG, CheckpointMeta, EpisodeProgress, LOG, Parts, TrainConfig, Trainer, run_id,
};
use crate::checkpoint;
use crate::error::AgentError;
use crate::explog::{ExperienceLog, LogSurvey, Window};
use crate::learner::QLearner;
use crate::replay::{Experience, StoredObs};

/// A run's checkpoint, read once: its configuration tells how to build the environments to
/// resume it on ([`super::TrainerBuilder::resume`]).
#[derive(Debug)]
pub(crate) struct SavedRun {
    dir: PathBuf,
    meta: CheckpointMeta,
    pub(super) state: crate::learner::LearnerState,
    config: TrainConfig,
}

impl SavedRun {
    /// Reads the checkpoint of the run in `dir`; `total_steps`, when given, replaces the
    /// budget (to train on).
    pub(crate) fn open(dir: &Path, total_steps: Option<u64>) -> Result<Self, AgentError> {
        let path = dir.join(CHECKPOINT);
        if !path.exists() && super::is_stepless_run(dir) {
            return Err(AgentError::Checkpoint(format!(
                "{} holds a run that stopped before its first step: there is nothing to \
                 resume. Start it again in place: tenon train --out {} (with the preset or \
                 --config it had)",
                dir.display(),
                dir.display()
            )));
        }
        if !path.exists() && dir.join(LOG).exists() {
            return Err(AgentError::Checkpoint(format!(
                "{} has an experience log with steps but no checkpoint.ckpt: the checkpoint \
                 was removed, and the run cannot be resumed without it",
                dir.display()
            )));
        }
        let (meta, state): (CheckpointMeta, _) = checkpoint::load(&path)?;
        let mut config = meta.config.clone();
        if let Some(t) = total_steps {
            if t < meta.counters.env_steps {
                return Err(AgentError::Config(format!(
                    "--steps {t} is below the {} steps the run has taken: give the new total \
                     budget (more than {})",
                    meta.counters.env_steps, meta.counters.env_steps
                )));
            }
            config.total_steps = t;
        }
        config.validate()?;
        // The run's config.toml must say what the checkpoint does: an edit would be ignored
        // silently otherwise (the budget aside, which --steps changes).
        let on_disk = dir.join(CONFIG);
        let text = tenon_core::input::read_input_text(
            &on_disk,
            "run configuration",
            tenon_core::input::MAX_CONFIG_BYTES,
        )?;
        let mut written: TrainConfig = toml::from_str(&text).map_err(|e| {
            AgentError::because(
                format!("invalid agent configuration: {}", on_disk.display()),
                e,
            )
        })?;
        written.total_steps = meta.config.total_steps;
        if written != meta.config {
            // Which of the two is the folder's own: the experience log was made with the
            // run's id, the hash of the configuration it started with.
            let log_id = ExperienceLog::read_run_id(&dir.join(LOG)).ok().flatten();
            if log_id.is_some() && log_id == run_id(&written).ok() && log_id != Some(meta.run_id) {
                return Err(AgentError::Checkpoint(format!(
                    "{} belongs to another run (id {:016x}; this folder's config.toml and \
                     experience.log are run {:016x}): put back this run's checkpoint, or \
                     resume the other run in its own folder",
                    path.display(),
                    meta.run_id,
                    log_id.unwrap_or(0)
                )));
            }
            return Err(AgentError::Config(format!(
                "{} differs from the configuration in the checkpoint: a resumed run goes on \
                 with the settings it was trained with. Undo the edit, or start a new run \
                 (tenon train --config) to change them",
                on_disk.display()
            )));
        }
        Ok(Self {
            dir: dir.to_owned(),
            meta,
            state,
            config,
        })
    }

    /// The run's resolved configuration, budget replaced.
    pub(crate) fn config(&self) -> &TrainConfig {
        &self.config
    }
}

impl<C: Cell, L: QLearner> Trainer<C, L>
where
    TaskError: From<C::Error>,
{
    /// Resumes a run opened with [`SavedRun::open`] with `learner` (freshly built from the
    /// run's configuration; the checkpoint's weights and optimizer state are imported into it)
    /// on the given environments (built from [`SavedRun::config`], as the run's were).
    pub(super) fn resume_with_learner(
        saved: SavedRun,
        mut learner: L,
        mut env: PegInHoleEnv<C>,
        eval_env: Option<PegInHoleEnv<C>>,
    ) -> Result<Self, AgentError> {
        let SavedRun {
            dir,
            meta,
            state,
            config: cfg,
        } = saved;
        let dir = dir.as_path();
        learner.import(&state)?;
        // Read and check everything before anything is changed: only then is a torn tail
        // cut, so a refused resume leaves the folder as it found it. The survey reads the log
        // from the index's last seek point before the checkpoint's records end; the window,
        // from the one before the oldest state the replay holds.
        let log_path = dir.join(LOG);
        let (survey, window) = restore_log(&meta, &cfg, &log_path)?;
        let expected_id = run_id(&cfg)?;
        let log = ExperienceLog::open_for_append(&log_path, &survey)?;
        let replay = window.replay;
        let mut counters = meta.counters.clone();
        let mut episode = meta.episode.clone();
        let mut demo_policy = cfg.demo_policy.teacher(env.geometry().action.z_peg_m);
        super::check_teacher_sees(&cfg, env.cell())?;
        let mut task_obs = None;
        let crashed = survey.records > meta.log_records;
        if !crashed && env.cell().replays_episodes() {
            // A clean stop: rebuild the episode in progress exactly.
            if let Some(ep) = &episode {
                task_obs = Some(replay_episode(
                    &mut env,
                    ep,
                    (&window.tail, window.tail_start),
                    &mut demo_policy,
                    cfg.teacher_in_agent_episodes(),
                )?);
            }
        } else if !crashed {
            // A clean stop on a robot: the episode in progress cannot be played again. Its
            // steps are kept; the episode is cut there, as after a crash.
            if let Some(ep) = &episode {
                tracing::warn!(
                    steps = ep.steps,
                    "resuming on a cell that cannot replay episodes: the episode in progress \
                     is cut after its {} logged steps",
                    ep.steps
                );
            }
            episode = None;
        } else {
            // A crash after the checkpoint: keep and count what was experienced since; the
            // interrupted episode is cut there (the replay's windows stop at the break).
            let extra = survey.records - meta.log_records;
            counters.env_steps += window.steps_after;
            counters.episodes += window.episodes_after;
            tracing::warn!(
                records = extra,
                "resuming after a crash: {extra} experience records since the checkpoint were \
                 kept; the episode in progress is cut"
            );
            episode = None;
            // The steps since went on past any phase the checkpoint left open.
            counters.unfinished = None;
        }
        let meta = CheckpointMeta {
            config: cfg,
            counters,
            episode,
            run_id: expected_id,
            ..meta
        };
        let parts = Parts {
            env,
            eval_env,
            learner,
            replay,
            log,
            task_obs,
            demo_policy,
        };
        Self::assemble(dir, meta, parts)
    }
}

/// Surveys the experience log, checks it against the checkpoint ([`check_log`]) and rebuilds
/// the replay from the records it holds: from the index's seek points, or from the whole log
/// when they do not chain into the records (a stale or damaged index costs time, not data).
fn restore_log(
    meta: &CheckpointMeta,
    cfg: &TrainConfig,
    log_path: &Path,
) -> Result<(LogSurvey, Window), AgentError> {
    let survey = LogSurvey::checked(log_path, meta.log_records, meta.log_digest)?;
    check_log(meta, cfg, &survey, log_path)?;
    if let Some(window) = survey.restore_window(log_path, cfg.replay, meta.log_records)? {
        return Ok((survey, window));
    }
    if !survey.read_whole_log() {
        tracing::warn!(
            "the index of {} does not agree with the log: reading the whole log",
            log_path.display()
        );
        let survey = LogSurvey::new(log_path, meta.log_records, false)?;
        check_log(meta, cfg, &survey, log_path)?;
        if let Some(window) = survey.restore_window(log_path, cfg.replay, meta.log_records)? {
            return Ok((survey, window));
        }
    }
    Err(AgentError::ExperienceLog(format!(
        "{} does not start with a reset record",
        log_path.display()
    )))
}

/// Checks the experience log against the checkpoint before anything is changed: it holds at
/// least the records the checkpoint covers, both are this run's (the id of its configuration),
/// and the covered records are the ones the checkpoint was written with.
fn check_log(
    meta: &CheckpointMeta,
    cfg: &TrainConfig,
    survey: &LogSurvey,
    log_path: &Path,
) -> Result<(), AgentError> {
    let have = survey.records;
    if have < meta.log_records {
        return Err(AgentError::ExperienceLog(format!(
            "the checkpoint covers {} records but {} holds {have}: the log is not the \
             one this checkpoint was written with",
            meta.log_records,
            log_path.display()
        )));
    }
    let expected_id = run_id(cfg)?;
    for (what, id) in [
        ("the checkpoint", meta.run_id),
        ("the experience log", survey.run_id.unwrap_or(0)),
    ] {
        if id != 0 && id != expected_id {
            return Err(AgentError::Checkpoint(format!(
                "{what} belongs to another run (id {id:016x}, this run is {expected_id:016x}): \
                 a checkpoint resumes only the run that wrote it"
            )));
        }
    }
    if let Some(d) = meta.log_digest
        && survey.digest_at != Some(d)
    {
        return Err(AgentError::Checkpoint(format!(
            "the checkpoint's {} experience records differ from the first {} of {}: the \
             checkpoint and the log were not written together",
            meta.log_records,
            meta.log_records,
            log_path.display()
        )));
    }
    Ok(())
}

/// Rebuilds the episode in progress on a deterministic environment: reset with its seed, then
/// its logged actions, every observation checked against the log.
/// A demonstration episode (and any episode, when the teacher may act in or label the agent's
/// own, `teacher_every_episode`) also replays through the teacher, whose state it rebuilds;
/// the steps it took and the labels it gave are checked against the log too. Returns the episode's latest observation.
fn replay_episode<C: Cell>(
    env: &mut PegInHoleEnv<C>,
    ep: &EpisodeProgress,
    (records, first): (&[Experience], u64),
    demo_policy: &mut SpiralPolicy,
    teacher_every_episode: bool,
) -> Result<Observation, AgentError>
where
    TaskError: From<C::Error>,
{
    // `records` are the log's last, from its last reset (numbered `first`) on.
    let start = ep
        .log_start
        .checked_sub(first)
        .and_then(|s| usize::try_from(s).ok())
        .unwrap_or(usize::MAX);
    let Some(Experience::Reset(first)) = records.get(start) else {
        return Err(AgentError::ExperienceLog(format!(
            "the checkpoint's episode starts at record {}, which is not the log's last reset",
            ep.log_start
        )));
    };
    let mismatch = |k: usize| {
        AgentError::ExperienceLog(format!(
            "the interrupted episode (seed {}) did not replay identically at step {k}: the \
             simulator or its configuration changed since the checkpoint",
            ep.seed
        ))
    };
    let mut obs = env.reset(ep.seed)?;
    if StoredObs::from_observation(&obs)? != *first {
        return Err(mismatch(0));
    }
    let teacher_sees = ep.demo || teacher_every_episode;
    if teacher_sees {
        demo_policy.reset(ep.seed);
        demo_policy.set_hole_estimate_error(env.hole_estimate_error_m());
        demo_policy.set_camera(env.cell().crop_rays().as_ref());
    }
    for (k, r) in records.iter().skip(start + 1).enumerate() {
        let Experience::Step {
            action,
            next,
            demo,
            taught: label,
            ..
        } = r
        else {
            return Err(mismatch(k + 1));
        };
        if teacher_sees {
            let taught = demo_policy.act(&obs)?;
            if (*demo && taught != *action) || label.is_some_and(|l| l != taught) {
                return Err(mismatch(k + 1));
            }
        } else if label.is_some() {
            return Err(mismatch(k + 1));
        }
        let result = env.step(*action)?;
        if StoredObs::from_observation(&result.observation)? != *next {
            return Err(mismatch(k + 1));
        }
        obs = result.observation;
    }
    Ok(obs)
}
