//! Several environments stepped together on a thread pool: what a vectorised RL library
//! (Gymnasium's `VectorEnv`, Stable-Baselines3's `VecEnv`) steps, and what fills a replay
//! buffer faster than one environment can.
//!
//! Each environment is its own [`PegInHoleEnv`]; a step takes one action per environment and
//! runs them on `threads` threads: the caller's and a [`rayon`] pool of `threads - 1` of its
//! own, each taking the next environment not yet taken until none is left (one thread: all in
//! the caller's thread). The caller works rather than waits because on this project's virtual
//! machines waking a sleeping thread is slow: handing each step to a pool thread and waiting
//! for it cost more than a quarter of a step's time, and a `rayon` `install` from outside the
//! pool (a worker is woken, it wakes another to steal, the caller is woken when both are
//! done) added 50-70 us to a round of two busy loops of 0.33-0.66 ms each. Taking
//! environments one at a time balances steps whose costs differ tenfold (free space against
//! a jam).
//! An episode is a function of its seed alone, and
//! an environment's episode seeds come from the vector's seed, its index and its episode
//! count, never from the order in which the threads ran: the results are the same, bit for
//! bit, for any number of threads (a test checks 1, 2 and 3 against each other).
//!
//! An environment whose episode ended is reset within the same step (Gymnasium's
//! "same-step" autoreset): its [`StepResult`] is the episode's last step, and
//! [`VecStep::reset`] holds the first observation of its next episode, which the next step's
//! action is for.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};

use crate::cell::{Cell, SimCell, SimCellConfig};
use crate::env::{EnvConfig, Observation, PegInHoleEnv, StepResult};
use crate::error::TaskError;
use tenon_core::Action;

/// What one vector step gives, one entry per environment.
#[derive(Debug, Clone, PartialEq)]
pub struct VecStep {
    /// The step of each environment (for one whose episode ended, its last step).
    pub results: Vec<StepResult>,
    /// For an environment whose episode ended at this step, the first observation of the
    /// episode it was reset into; `None` for the others.
    pub reset: Vec<Option<Observation>>,
}

/// `N` environments and a pool of threads to step them on.
pub struct VecEnv<C: Cell> {
    envs: Vec<PegInHoleEnv<C>>,
    /// Episodes begun so far, per environment.
    episodes: Vec<u64>,
    seed: u64,
    /// The threads beside the caller's (`threads - 1` of them); `None` for one thread.
    pool: Option<rayon::ThreadPool>,
    threads: usize,
}

impl<C: Cell> std::fmt::Debug for VecEnv<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VecEnv")
            .field("num_envs", &self.envs.len())
            .field("threads", &self.threads)
            .field("seed", &self.seed)
            .finish_non_exhaustive()
    }
}

impl VecEnv<SimCell> {
    /// `num_envs` simulated environments of one configuration (environment `i`'s cell is
    /// seeded from `seed` and `i`), stepped on `threads` threads.
    pub fn simulated(
        num_envs: usize,
        cfg: &EnvConfig,
        cell: &SimCellConfig,
        seed: u64,
        threads: usize,
    ) -> Result<Self, TaskError> {
        if num_envs == 0 || num_envs > 4096 {
            return Err(TaskError::VecEnv(format!(
                "a vector of {num_envs} environments; give 1 to 4096"
            )));
        }
        let envs = (0..num_envs as u64)
            .map(|i| PegInHoleEnv::simulated(cfg.clone(), cell, seed.wrapping_add(i)))
            .collect::<Result<Vec<_>, _>>()?;
        Self::new(envs, seed, threads)
    }
}

impl<C: Cell> VecEnv<C>
where
    TaskError: From<C::Error>,
{
    /// The environments `envs`, stepped on `threads` threads (1 to 256); episode seeds derive
    /// from `seed`.
    pub fn new(envs: Vec<PegInHoleEnv<C>>, seed: u64, threads: usize) -> Result<Self, TaskError> {
        if envs.is_empty() {
            return Err(TaskError::VecEnv("a vector of no environments".into()));
        }
        if !(1..=256).contains(&threads) {
            return Err(TaskError::VecEnv(format!(
                "{threads} threads for a vector environment; give 1 to 256"
            )));
        }
        let pool = if threads == 1 {
            None
        } else {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads - 1)
                .thread_name(|i| format!("tenon-vec-env-{i}"))
                .build()
                .map_err(|e| {
                    TaskError::because("vector environment: starting the thread pool", e)
                })?;
            Some(pool)
        };
        let n = envs.len();
        Ok(Self {
            envs,
            episodes: vec![0; n],
            seed,
            pool,
            threads,
        })
    }

    /// Number of environments.
    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// The environments, to read (their cells, their configuration).
    pub fn envs(&self) -> &[PegInHoleEnv<C>] {
        &self.envs
    }

    /// The seed of environment `env`'s episode number `episode` (from 0): a mix of the
    /// vector's seed, the index and the count, so that no two episodes of a vector share one.
    pub fn episode_seed(&self, env: usize, episode: u64) -> u64 {
        episode_seed(self.seed, env as u64, episode)
    }

    /// Starts the next episode of every environment; the vector's first reset starts
    /// episode 0 of each. With `seed`, the vector starts over from that seed first, its
    /// episode counts at 0 (Gymnasium's `reset(seed=...)`).
    pub fn reset(&mut self, seed: Option<u64>) -> Result<Vec<Observation>, TaskError> {
        if let Some(s) = seed {
            self.seed = s;
            self.episodes.iter_mut().for_each(|e| *e = 0);
        }
        let base = self.seed;
        let results = self.map_envs(|i, env, count| {
            let obs = env.reset(episode_seed(base, i as u64, *count))?;
            *count += 1;
            Ok(obs)
        });
        results.into_iter().collect()
    }

    /// One step of every environment, `actions[i]` for environment `i`; an environment whose
    /// episode ends is reset into its next one.
    pub fn step(&mut self, actions: &[Action]) -> Result<VecStep, TaskError> {
        if actions.len() != self.envs.len() {
            return Err(TaskError::VecEnv(format!(
                "{} actions for {} environments",
                actions.len(),
                self.envs.len()
            )));
        }
        let base = self.seed;
        let results = self.map_envs(|i, env, count| {
            let r = env.step(actions[i])?;
            let next = if r.terminated || r.truncated {
                let obs = env.reset(episode_seed(base, i as u64, *count))?;
                *count += 1;
                Some(obs)
            } else {
                None
            };
            Ok::<_, TaskError>((r, next))
        });
        let mut out = VecStep {
            results: Vec::with_capacity(self.envs.len()),
            reset: Vec::with_capacity(self.envs.len()),
        };
        for r in results {
            let (step, reset) = r?;
            out.results.push(step);
            out.reset.push(reset);
        }
        Ok(out)
    }
}

impl<C: Cell> VecEnv<C> {
    /// `f(index, environment, its episode count)` for every environment, on the caller's
    /// thread and the pool's, the results in environment order.
    fn map_envs<T, F>(&mut self, f: F) -> Vec<T>
    where
        T: Send,
        F: Fn(usize, &mut PegInHoleEnv<C>, &mut u64) -> T + Sync + Send,
    {
        let (envs, episodes) = (&mut self.envs, &mut self.episodes);
        let Some(pool) = &self.pool else {
            return envs
                .iter_mut()
                .zip(episodes.iter_mut())
                .enumerate()
                .map(|(i, (env, count))| f(i, env, count))
                .collect();
        };
        let n = envs.len();
        // Each environment behind a lock of its own, taken once, by whichever thread draws
        // its index: never contended, it only hands the `&mut` across threads.
        let work: Vec<Mutex<(&mut PegInHoleEnv<C>, &mut u64)>> = envs
            .iter_mut()
            .zip(episodes.iter_mut())
            .map(Mutex::new)
            .collect();
        let next = AtomicUsize::new(0);
        let done = Mutex::new(Vec::with_capacity(n));
        let run = || {
            let mut mine = Vec::new();
            loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(slot) = work.get(i) else { break };
                let mut guard = slot.lock().unwrap_or_else(PoisonError::into_inner);
                let (env, count) = &mut *guard;
                mine.push((i, f(i, env, count)));
            }
            done.lock()
                .unwrap_or_else(PoisonError::into_inner)
                .append(&mut mine);
        };
        pool.in_place_scope(|scope| {
            for _ in 0..pool.current_num_threads().min(n - 1) {
                scope.spawn(|_| run());
            }
            run();
        });
        let mut done = done.into_inner().unwrap_or_else(PoisonError::into_inner);
        // Which thread ran what varies; the order given back does not.
        done.sort_unstable_by_key(|(i, _)| *i);
        done.into_iter().map(|(_, t)| t).collect()
    }
}

/// SplitMix64 of the three numbers: well spread, and the same on every platform.
fn episode_seed(seed: u64, env: u64, episode: u64) -> u64 {
    let mut z = seed
        ^ env.wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ episode.wrapping_mul(0xc2b2_ae3d_27d4_eb4f);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::StartMode;
    use tenon_core::Rng;

    fn run(threads: usize) -> Vec<u64> {
        let cfg = EnvConfig {
            start_mode: StartMode::Random,
            max_steps: 40,
            ..EnvConfig::default()
        };
        let mut v = VecEnv::simulated(3, &cfg, &SimCellConfig::default(), 9, threads).unwrap();
        let mut bits = Vec::new();
        let push = |bits: &mut Vec<u64>, o: &Observation| {
            bits.extend(o.pose.iter().chain(&o.wrench).map(|x| x.to_bits()));
            bits.extend(o.image.iter().flatten().map(|p| u64::from(*p)));
        };
        for o in v.reset(None).unwrap() {
            push(&mut bits, &o);
        }
        let mut rng = Rng::seed_from_u64(4);
        let mut resets = 0;
        for _ in 0..100 {
            let actions: Vec<Action> = (0..3)
                .map(|_| Action::wrapping(rng.below(33) as usize))
                .collect();
            let s = v.step(&actions).unwrap();
            for (r, next) in s.results.iter().zip(&s.reset) {
                push(&mut bits, &r.observation);
                bits.push(r.reward.to_bits());
                bits.push(u64::from(r.terminated) | u64::from(r.truncated) << 1);
                if let Some(o) = next {
                    push(&mut bits, o);
                    resets += 1;
                }
            }
        }
        assert!(resets >= 6, "episodes of at most 40 steps end: {resets}");
        bits
    }

    #[test]
    fn results_do_not_depend_on_the_number_of_threads() {
        let one = run(1);
        assert!(run(2) == one);
        assert!(run(3) == one);
    }

    #[test]
    fn environments_differ_and_reset_with_a_seed_starts_over() {
        let cfg = EnvConfig {
            start_mode: StartMode::Random,
            ..EnvConfig::default()
        };
        let mut v = VecEnv::simulated(2, &cfg, &SimCellConfig::default(), 1, 2).unwrap();
        let first = v.reset(Some(5)).unwrap();
        assert_ne!(first[0].pose, first[1].pose, "each its own episode");
        let next = v.reset(None).unwrap();
        assert_ne!(next[0].pose, first[0].pose, "the next episode");
        assert_eq!(v.reset(Some(5)).unwrap(), first);
    }

    #[test]
    fn bad_sizes_are_errors() {
        let cfg = EnvConfig::default();
        let cell = SimCellConfig::default();
        assert!(VecEnv::simulated(0, &cfg, &cell, 0, 1).is_err());
        assert!(VecEnv::simulated(1, &cfg, &cell, 0, 0).is_err());
        let mut v = VecEnv::simulated(2, &cfg, &cell, 0, 1).unwrap();
        v.reset(None).unwrap();
        let err = v.step(&[Action::wrapping(0)]).unwrap_err().to_string();
        assert!(err.contains("1 actions for 2 environments"), "{err}");
    }
}
