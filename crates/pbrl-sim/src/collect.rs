//! Collection recipes (paper appendix G.1, after Hejna & Sadigh's IPL code).
//!
//! | behaviour | acts | layout |
//! |---|---|---|
//! | `expert` | the task's scripted expert | the task's fixed layout |
//! | `goal-expert` | the task's expert | object/goal layout drawn per episode |
//! | `cross-expert` | the expert of another task (drawn per episode) | drawn per episode |
//! | `random` | uniform in [−1, 1]^d | drawn per episode |
//! | `eps-greedy` | the expert with probability 0.5, else uniform | drawn per episode |
//!
//! `medium-expert` = 50 expert + 50 goal-expert + 100 cross-expert + 200 random +
//! 200 eps-greedy = 600 episodes with N(0, 1) noise added to every action, then clipped;
//! `--episodes` scales the counts (largest remainders), keeping the ratios. The other recipes
//! are one behaviour without noise unless a noise level is given.
//!
//! Episode `i` draws everything (layout seed, cross task, random actions, noise) from its own
//! generator seeded by `(seed, i)`, so the store does not depend on how episodes are split
//! over worker processes, and the same seed gives the same store.
use crate::bridge::{Bridge, BridgeLocation};
use crate::{Error, Result};
use pbrl_pairs::rng::{splitmix64, Rng};
use pbrl_store::Episode;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// Who acts in an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Behaviour {
    /// The task's expert on the fixed layout.
    Expert,
    /// The task's expert on drawn layouts and goals.
    GoalExpert,
    /// Another task's expert.
    CrossExpert,
    /// Uniform random actions.
    Random,
    /// Expert with probability 0.5, else random.
    EpsGreedy,
}

impl Behaviour {
    /// The source label written to the store.
    pub fn label(self) -> &'static str {
        match self {
            Behaviour::Expert => "expert",
            Behaviour::GoalExpert => "goal-expert",
            Behaviour::CrossExpert => "cross-expert",
            Behaviour::Random => "random",
            Behaviour::EpsGreedy => "eps-greedy",
        }
    }
}

/// A collection recipe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Recipe {
    /// Only `expert` episodes.
    Expert,
    /// Only `goal-expert` episodes.
    GoalExpert,
    /// Only `cross-expert` episodes.
    CrossExpert,
    /// Only `random` episodes.
    Random,
    /// Only `eps-greedy` episodes.
    EpsGreedy,
    /// The paper's mix (see the module docs).
    MediumExpert,
}

/// The paper's medium-expert composition for 600 episodes.
pub const MEDIUM_EXPERT: [(Behaviour, u32); 5] = [
    (Behaviour::Expert, 50),
    (Behaviour::GoalExpert, 50),
    (Behaviour::CrossExpert, 100),
    (Behaviour::Random, 200),
    (Behaviour::EpsGreedy, 200),
];
/// Episodes of the paper's medium-expert datasets (1800 for box-close and sweep).
pub const MEDIUM_EXPERT_EPISODES: u32 = 600;
/// Standard deviation of the Gaussian action noise of `medium-expert`.
pub const MEDIUM_EXPERT_NOISE_STD: f64 = 1.0;
/// Episodes of the single-behaviour recipes when not given.
pub const DEFAULT_EPISODES: u32 = 10;
/// ε of `eps-greedy`: the greedy (expert) action is taken with probability 1 − ε.
pub const EPS_GREEDY_EPSILON: f64 = 0.5;

/// Behaviour of every episode, in store order.
pub fn plan(recipe: Recipe, episodes: Option<u32>) -> Vec<Behaviour> {
    let single = |b: Behaviour| vec![b; episodes.unwrap_or(DEFAULT_EPISODES) as usize];
    match recipe {
        Recipe::Expert => single(Behaviour::Expert),
        Recipe::GoalExpert => single(Behaviour::GoalExpert),
        Recipe::CrossExpert => single(Behaviour::CrossExpert),
        Recipe::Random => single(Behaviour::Random),
        Recipe::EpsGreedy => single(Behaviour::EpsGreedy),
        Recipe::MediumExpert => {
            let n = episodes.unwrap_or(MEDIUM_EXPERT_EPISODES) as u64;
            let total = MEDIUM_EXPERT_EPISODES as u64;
            // Largest remainders: floor shares, then the leftovers to the largest fractions
            // (ties to the earlier behaviour), so the counts add up to n exactly.
            let mut counts: Vec<(u64, u64, usize)> =
                MEDIUM_EXPERT.iter().enumerate().map(|(i, &(_, c))| (c as u64 * n / total, c as u64 * n % total, i)).collect();
            let left = n - counts.iter().map(|c| c.0).sum::<u64>();
            let mut order: Vec<usize> = (0..counts.len()).collect();
            order.sort_by_key(|&i| (std::cmp::Reverse(counts[i].1), i));
            for &i in order.iter().take(left as usize) {
                counts[i].0 += 1;
            }
            counts.iter().flat_map(|&(c, _, i)| std::iter::repeat_n(MEDIUM_EXPERT[i].0, c as usize)).collect()
        }
    }
}

/// Options of [`collect`].
#[derive(Debug, Clone)]
pub struct CollectOptions {
    /// `metaworld:TASK-v3`.
    pub env: String,
    /// Recipe.
    pub recipe: Recipe,
    /// Episodes (recipe default when `None`).
    pub episodes: Option<u32>,
    /// Seed.
    pub seed: u64,
    /// Action noise std (recipe default when `None`: 1.0 for medium-expert, else 0).
    pub noise_std: Option<f64>,
    /// Bridge processes stepping in parallel.
    pub workers: usize,
    /// Record each step's simulator state (the store's `sim_state` column), so that
    /// segments can be rendered again (`pbrl-data label`), where the simulator reports one.
    pub record_state: bool,
}

impl CollectOptions {
    /// The noise level in force.
    pub fn noise(&self) -> f64 {
        self.noise_std.unwrap_or(if self.recipe == Recipe::MediumExpert { MEDIUM_EXPERT_NOISE_STD } else { 0.0 })
    }
}

/// Widths of the environment, known after the first bridge started.
#[derive(Debug, Clone)]
pub struct Dims {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// The simulator state each episode records, when asked to.
    pub sim_state: Option<pbrl_store::SimState>,
}

fn episode_rng(seed: u64, i: u64) -> Rng {
    let mut s = seed ^ i.wrapping_mul(0xA076_1D64_78BD_642F);
    Rng::new(splitmix64(&mut s))
}

/// Runs one episode of `behaviour` as episode `i`; stops with an error at the next step once
/// `cancel` is set.
#[allow(clippy::too_many_arguments)]
fn run_episode(b: &mut Bridge, task: &str, cross_tasks: &[String], behaviour: Behaviour, i: u64, seed: u64, noise: f64, record_state: bool, cancel: &AtomicBool) -> Result<Episode> {
    let mut rng = episode_rng(seed, i);
    let layout_seed = rng.next_u64() >> 1; // numpy seeds must fit in 63 bits
    let (od, ad) = (b.info.obs_dim, b.info.action_dim);
    let acting_task = match behaviour {
        Behaviour::CrossExpert => cross_tasks[rng.below(cross_tasks.len() as u64) as usize].clone(),
        _ => task.to_string(),
    };
    let randomize = behaviour != Behaviour::Expert;
    let mut obs = b.reset(layout_seed, randomize)?;
    let mut ep = Episode::new(i, behaviour.label(), od, ad);
    ep.success = Some(Vec::with_capacity(b.info.max_steps));
    let mut action = vec![0f32; ad];
    loop {
        if cancel.load(Ordering::Relaxed) {
            return Err(Error::Cancelled);
        }
        if record_state {
            let s = b.state()?; // at s_t, before a_t
            ep.sim_state.get_or_insert_with(Vec::new).extend_from_slice(&s);
        }
        let greedy = match behaviour {
            Behaviour::Random => false,
            Behaviour::EpsGreedy => rng.unit() >= EPS_GREEDY_EPSILON,
            _ => true,
        };
        if greedy {
            action = b.expert_action(&acting_task)?;
        } else {
            for a in action.iter_mut() {
                *a = (2.0 * rng.unit() - 1.0) as f32;
            }
        }
        if noise > 0.0 {
            for a in action.iter_mut() {
                *a = (*a as f64 + noise * rng.normal()) as f32;
            }
        }
        for a in action.iter_mut() {
            *a = a.clamp(-1.0, 1.0);
        }
        let r = b.step(&action)?;
        ep.push_step(&obs, &action, r.reward, &r.obs, r.terminated, r.truncated, Some(r.success));
        obs = r.obs;
        if r.terminated || r.truncated {
            return Ok(ep);
        }
        if ep.len() > 10 * b.info.max_steps.max(1) {
            return Err(Error::Bridge(format!("episode {i} did not end within {} steps", ep.len())));
        }
    }
}

/// What a worker tells the collecting thread.
enum Report {
    /// Its bridge started: the environment's widths.
    Started(Dims),
    /// Episode `i`, or why it could not be run.
    Episode(usize, Result<Episode>),
    /// Its bridge did not start, or cannot run the task.
    Failed(Error),
}

/// Stops a collection's workers when the collecting thread leaves, whichever way: sets the
/// flag every worker checks between steps and kills the bridges, so that a worker blocked in
/// a call to its bridge returns at once.
struct Cancel<'a> {
    flag: &'a AtomicBool,
    bridges: &'a Mutex<Vec<u32>>,
}

impl Drop for Cancel<'_> {
    fn drop(&mut self) {
        if self.flag.swap(true, Ordering::SeqCst) {
            return;
        }
        for &pid in self.bridges.lock().unwrap_or_else(|e| e.into_inner()).iter() {
            crate::bridge::kill_bridge(pid);
        }
    }
}

/// Collects the recipe's episodes, handing them to `sink` in episode order; `dims_known`
/// hears the environment's widths once the first bridge started. Returns those widths.
///
/// Any failure ends the collection at once: an error from `dims_known` or `sink` (the
/// writer's), or from a bridge (it exited, or answered with an error). The workers stop
/// within a step and their bridges are killed and reaped before this returns; the first
/// error is the one returned. (An interrupt is the binary's: its handler kills the bridges
/// with [`crate::bridge::kill_all`], and they die with the process in any case.)
pub fn collect(loc: &BridgeLocation, opts: &CollectOptions, dims_known: &mut dyn FnMut(Dims) -> Result<()>, sink: &mut dyn FnMut(Episode) -> Result<()>) -> Result<Dims> {
    let plan = plan(opts.recipe, opts.episodes);
    if plan.is_empty() {
        return Err(Error::Invalid("no episodes to collect".into()));
    }
    let (family, task) = opts.env.split_once(':').ok_or_else(|| Error::Invalid(format!("environment '{}' is not FAMILY:TASK (e.g. metaworld:drawer-open-v3)", opts.env)))?;
    if family != "metaworld" {
        return Err(Error::Invalid(format!("collect supports metaworld:TASK-v3 environments, not '{family}'")));
    }
    let workers = opts.workers.clamp(1, plan.len());
    let noise = opts.noise();
    if !(noise.is_finite() && noise >= 0.0) {
        return Err(Error::Invalid(format!("noise std must be finite and >= 0, got {noise}")));
    }
    let stop = AtomicBool::new(false);
    let bridges = Mutex::new(Vec::<u32>::new());
    std::thread::scope(|s| -> Result<Dims> {
        // Created inside the scope: leaving it early drops the receiver, so a worker blocked
        // on a full channel wakes with an error instead of waiting for ever.
        let (tx, rx) = std::sync::mpsc::sync_channel::<Report>(2 * workers);
        let guard = Cancel { flag: &stop, bridges: &bridges };
        for w in 0..workers {
            let tx = tx.clone();
            let (plan, stop, bridges) = (&plan, &stop, &bridges);
            s.spawn(move || {
                if stop.load(Ordering::SeqCst) {
                    return;
                }
                let mut bridge = match Bridge::spawn(loc, &opts.env, opts.seed) {
                    Ok(b) => b,
                    Err(e) => {
                        let _ = tx.send(Report::Failed(e));
                        return;
                    }
                };
                bridges.lock().unwrap_or_else(|e| e.into_inner()).push(bridge.pid());
                // a cancel that came while this bridge started found no pid to kill
                if stop.load(Ordering::SeqCst) {
                    return;
                }
                if !bridge.info.tasks.iter().any(|t| t == task) {
                    let _ = tx.send(Report::Failed(Error::Invalid(format!("no scripted expert for '{task}'"))));
                    return;
                }
                // recorded where the simulator reports a state (the bridge's MAKE reply)
                let sim_state = if opts.record_state { bridge.info.sim_state() } else { None };
                let record = sim_state.is_some();
                if tx.send(Report::Started(Dims { obs_dim: bridge.info.obs_dim, action_dim: bridge.info.action_dim, sim_state })).is_err() {
                    return;
                }
                let cross: Vec<String> = bridge.info.tasks.iter().filter(|t| *t != task).cloned().collect();
                for i in (w..plan.len()).step_by(workers) {
                    let r = run_episode(&mut bridge, task, &cross, plan[i], i as u64, opts.seed, noise, record, stop);
                    let failed = r.is_err();
                    if tx.send(Report::Episode(i, r)).is_err() || failed {
                        return;
                    }
                }
            });
        }
        drop(tx);
        let mut dims = None;
        // Episodes arrive out of order from the workers; write them in order.
        let mut pending: BTreeMap<usize, Episode> = BTreeMap::new();
        let mut next = 0usize;
        for report in rx.iter() {
            match report {
                Report::Failed(e) => return Err(e),
                Report::Started(d) => {
                    if dims.is_none() {
                        dims_known(d.clone())?;
                        dims = Some(d);
                    }
                }
                Report::Episode(i, ep) => {
                    pending.insert(i, ep?);
                    while let Some(ep) = pending.remove(&next) {
                        sink(ep)?;
                        next += 1;
                    }
                }
            }
        }
        drop(guard); // every worker has ended: nothing left to stop
        let dims = dims.ok_or_else(|| Error::Bridge("no bridge started".into()))?;
        if next != plan.len() {
            return Err(Error::Bridge(format!("collected {next} of {} episodes", plan.len())));
        }
        Ok(dims)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medium_expert_keeps_the_ratios() {
        let count = |p: &[Behaviour], b: Behaviour| p.iter().filter(|&&x| x == b).count();
        let p = plan(Recipe::MediumExpert, None);
        assert_eq!(p.len(), 600);
        assert_eq!([count(&p, Behaviour::Expert), count(&p, Behaviour::GoalExpert), count(&p, Behaviour::CrossExpert), count(&p, Behaviour::Random), count(&p, Behaviour::EpsGreedy)], [50, 50, 100, 200, 200]);
        let p = plan(Recipe::MediumExpert, Some(1800));
        assert_eq!(count(&p, Behaviour::CrossExpert), 300);
        let p = plan(Recipe::MediumExpert, Some(13));
        assert_eq!(p.len(), 13);
        // 13/600 of (50, 50, 100, 200, 200) = (1.08, 1.08, 2.17, 4.33, 4.33): floors 1,1,2,4,4 = 12,
        // one left for the largest remainder (random, the earlier of the two 0.33s).
        assert_eq!([count(&p, Behaviour::Expert), count(&p, Behaviour::GoalExpert), count(&p, Behaviour::CrossExpert), count(&p, Behaviour::Random), count(&p, Behaviour::EpsGreedy)], [1, 1, 2, 5, 4]);
        assert_eq!(plan(Recipe::Random, Some(3)), vec![Behaviour::Random; 3]);
    }
}

/// Outcome of an evaluation.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    /// Environment.
    pub env: String,
    /// Episodes run.
    pub episodes: usize,
    /// Share of episodes with `info["success"]` at any step.
    pub success_rate: f64,
    /// Mean undiscounted return.
    pub mean_return: f64,
    /// Per episode, in order.
    pub per_episode: Vec<EpisodeOutcome>,
}

/// One evaluation episode.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EpisodeOutcome {
    /// The seed its RESET sent to the bridge (layout and goal; DMControl's initial state).
    pub reset_seed: u64,
    /// `info["success"]` at any step (always false on DMControl).
    pub success: bool,
    /// Undiscounted return.
    pub episode_return: f64,
    /// Steps until termination or the time limit.
    pub steps: usize,
}

/// Runs `episodes` evaluation episodes: episode `i` starts from the layout drawn from
/// `(seed, i)` (randomised goals, as in the datasets' non-expert recipes) and `act` chooses
/// every action from the current observation. Success is `info["success"]` at any step.
pub fn evaluate(loc: &BridgeLocation, env: &str, episodes: usize, seed: u64, act: &mut dyn FnMut(&mut Bridge, &[f32]) -> Result<Vec<f32>>) -> Result<EvalReport> {
    let mut bridge = Bridge::spawn(loc, env, seed)?;
    let mut per_episode = Vec::with_capacity(episodes);
    for i in 0..episodes {
        let mut rng = episode_rng(seed ^ 0xE7A1_0000_0000_0000, i as u64);
        let reset_seed = rng.next_u64() >> 1;
        let mut obs = bridge.reset(reset_seed, true)?;
        let (mut success, mut ret, mut steps) = (false, 0.0f64, 0usize);
        loop {
            let mut a = act(&mut bridge, &obs)?;
            if a.len() != bridge.info.action_dim {
                return Err(Error::Invalid(format!("the policy gives {} actions, {env} takes {}", a.len(), bridge.info.action_dim)));
            }
            for x in a.iter_mut() {
                *x = x.clamp(-1.0, 1.0);
            }
            let r = bridge.step(&a)?;
            success |= r.success;
            ret += r.reward as f64;
            steps += 1;
            obs = r.obs;
            if r.terminated || r.truncated || steps > 10 * bridge.info.max_steps.max(1) {
                break;
            }
        }
        per_episode.push(EpisodeOutcome { reset_seed, success, episode_return: ret, steps });
    }
    let n = per_episode.len().max(1) as f64;
    Ok(EvalReport {
        env: env.to_string(),
        episodes,
        success_rate: per_episode.iter().filter(|e| e.success).count() as f64 / n,
        mean_return: per_episode.iter().map(|e| e.episode_return).sum::<f64>() / n,
        per_episode,
    })
}
