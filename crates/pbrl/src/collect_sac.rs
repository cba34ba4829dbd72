//! `pbrl collect --recipe sac-replay`: online SAC in the real simulator, whose whole replay
//! buffer, in the order it was collected, becomes a store (the *medium-replay* datasets of
//! the paper's Tables 3 and 5, made the way Choi et al.'s were). It lives in `pbrl`, not
//! `pbrl-data`, because SAC needs libtorch and `pbrl-data` stays free of it.
//!
//! Each finished episode is written to the store at once (the store grows while SAC trains);
//! its `source` is the training phase it started in (`sac-0-100k`, `sac-100k-200k`, ... by
//! `--phase-steps`), so `pbrl-data filter --where "source = 'sac-0-100k'"` selects early data.
//! The manifest's `sac` field holds the agent's configuration and its own evaluation curve.
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use pbrl_learn::agent::TransitionBatch;
use pbrl_learn::sac::{Sac, SacConfig, SacMetrics};
use pbrl_pairs::rng::Rng;
use pbrl_sim::bridge::{Bridge, BridgeLocation};
use pbrl_store::{Episode, StoreWriter, StoreWriterOptions};
use std::path::PathBuf;
use tch::{Device, Tensor};

#[derive(Clone, Copy, ValueEnum)]
pub enum CollectRecipe {
    /// The replay buffer of online SAC (medium-replay).
    SacReplay,
}

/// Flags of `pbrl collect`.
#[derive(Args)]
pub struct CollectArgs {
    /// Environment: metaworld:TASK-v3 or dmc:DOMAIN-TASK.
    #[arg(long)]
    env: String,
    /// What to collect.
    #[arg(long, value_enum, default_value_t = CollectRecipe::SacReplay)]
    recipe: CollectRecipe,
    /// Environment steps (= transitions in the store; SAC updates once per step after the
    /// warm-up).
    #[arg(long)]
    steps: u64,
    /// Uniformly random actions for this many first steps, no updates.
    #[arg(long, default_value_t = 5000)]
    warmup: u64,
    /// Transitions per SAC update.
    #[arg(long, default_value_t = 512)]
    batch: usize,
    /// Hidden widths of SAC's critics and actor.
    #[arg(long, value_delimiter = ',', default_values_t = vec![256i64, 256, 256])]
    hidden: Vec<i64>,
    /// Adam learning rate (critics, actor, temperature).
    #[arg(long, default_value_t = 3e-4)]
    lr: f64,
    /// Discount.
    #[arg(long, default_value_t = 0.99)]
    gamma: f64,
    /// Evaluate the deterministic policy every this many steps (0: only at the end).
    #[arg(long, default_value_t = 10_000)]
    eval_every: u64,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 5)]
    eval_episodes: usize,
    /// Length of a training phase in the episodes' `source` labels.
    #[arg(long, default_value_t = 100_000)]
    phase_steps: u64,
    /// Seed (environment layouts, warm-up actions, SAC's networks and draws).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Torch threads.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(i32).range(1..))]
    threads: i32,
    /// Treat denormal floats as zero (x86-64 FTZ/DAZ): SAC's Adam moments of dead units
    /// decay into the denormal range late in a long collection, where they slow each update.
    /// It may change the buffer's low bits (none changed in 5000 steps from a 40k-step
    /// checkpoint), so it is recorded and a resume must match it.
    #[arg(long)]
    flush_denormals: bool,
    /// Output store (a directory, or FILE.mcap).
    #[arg(short, long)]
    output: PathBuf,
    /// Replace OUTPUT if it exists.
    #[arg(long, conflicts_with = "resume")]
    force: bool,
    /// Save the agent, the replay buffer and the generator at the first episode end after
    /// every this many steps, in OUTPUT.sac-checkpoint/ (0: never); removed when the store
    /// is complete.
    #[arg(long, default_value_t = 10_000)]
    checkpoint_every: u64,
    /// Continue a killed collection from OUTPUT.sac-checkpoint/ (same flags): the finished
    /// store equals an uninterrupted one.
    #[arg(long)]
    resume: bool,
    /// Record each step's simulator state too (the store's `sim_state` column, what `pbrl-data
    /// label` renders segments from): about 160 more floats a step in memory, in every
    /// checkpoint and in the store (Meta-World), so off unless asked.
    #[arg(long)]
    sim_state: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// One evaluation of the deterministic policy.
#[derive(Debug, Clone)]
struct EvalPoint {
    step: u64,
    success_rate: f64,
    mean_return: f64,
}

/// The replay buffer: every transition, in collection order.
struct Replay {
    od: usize,
    ad: usize,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    not_done: Vec<f32>,
    truncated: Vec<f32>,
    success: Vec<f32>,
    /// Width of a recorded simulator state (0: none recorded).
    state_dim: usize,
    sim_state: Vec<f32>,
}

impl Replay {
    fn len(&self) -> usize {
        self.reward.len()
    }

    #[allow(clippy::too_many_arguments)]
    fn push(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], terminated: bool, truncated: bool, success: bool) {
        self.obs.extend_from_slice(obs);
        self.action.extend_from_slice(action);
        self.reward.push(reward);
        self.next_obs.extend_from_slice(next_obs);
        self.not_done.push(if terminated { 0.0 } else { 1.0 });
        self.truncated.push(if truncated { 1.0 } else { 0.0 });
        self.success.push(if success { 1.0 } else { 0.0 });
    }

    /// Rows `[first, first + len)` as the store's episode.
    fn episode(&self, id: u64, source: &str, first: usize, len: usize, with_success: bool) -> Episode {
        let (od, ad) = (self.od, self.ad);
        let mut ep = Episode::new(id, source, od, ad);
        if with_success {
            ep.success = Some(Vec::new());
        }
        if self.state_dim > 0 {
            ep.sim_state = Some(self.sim_state[first * self.state_dim..(first + len) * self.state_dim].to_vec());
        }
        for i in first..first + len {
            ep.push_step(&self.obs[i * od..(i + 1) * od], &self.action[i * ad..(i + 1) * ad], self.reward[i], &self.next_obs[i * od..(i + 1) * od], self.not_done[i] == 0.0, self.truncated[i] != 0.0, with_success.then_some(self.success[i] != 0.0));
        }
        ep
    }

    fn tensors(&self) -> Vec<(String, Tensor)> {
        let n = self.len() as i64;
        let mut v = vec![
            ("replay.obs".into(), Tensor::from_slice(&self.obs).view([n, self.od as i64])),
            ("replay.action".into(), Tensor::from_slice(&self.action).view([n, self.ad as i64])),
            ("replay.reward".into(), Tensor::from_slice(&self.reward)),
            ("replay.next_obs".into(), Tensor::from_slice(&self.next_obs).view([n, self.od as i64])),
            ("replay.not_done".into(), Tensor::from_slice(&self.not_done)),
            ("replay.truncated".into(), Tensor::from_slice(&self.truncated)),
            ("replay.success".into(), Tensor::from_slice(&self.success)),
        ];
        if self.state_dim > 0 {
            v.push(("replay.sim_state".into(), Tensor::from_slice(&self.sim_state).view([n, self.state_dim as i64])));
        }
        v
    }

    fn restore(&mut self, t: &std::collections::HashMap<String, Tensor>, rows: usize) -> Result<()> {
        let get = |k: &str, width: usize| -> Result<Vec<f32>> {
            let x = t.get(k).with_context(|| format!("checkpoint lacks '{k}'"))?;
            let v = Vec::<f32>::try_from(x.reshape([-1]))?;
            if v.len() != rows * width {
                bail!("checkpoint '{k}' holds {} values, expected {}", v.len(), rows * width);
            }
            Ok(v)
        };
        (self.obs, self.action, self.reward) = (get("replay.obs", self.od)?, get("replay.action", self.ad)?, get("replay.reward", 1)?);
        (self.next_obs, self.not_done) = (get("replay.next_obs", self.od)?, get("replay.not_done", 1)?);
        (self.truncated, self.success) = (get("replay.truncated", 1)?, get("replay.success", 1)?);
        if self.state_dim > 0 {
            self.sim_state = get("replay.sim_state", self.state_dim)?;
        }
        Ok(())
    }

    fn sample(&self, rng: &mut Rng, n: usize) -> TransitionBatch {
        let (od, ad) = (self.od, self.ad);
        let (mut o, mut a, mut r, mut o2, mut d) = (Vec::with_capacity(n * od), Vec::with_capacity(n * ad), Vec::with_capacity(n), Vec::with_capacity(n * od), Vec::with_capacity(n));
        for _ in 0..n {
            let i = rng.below(self.len() as u64) as usize;
            o.extend_from_slice(&self.obs[i * od..(i + 1) * od]);
            a.extend_from_slice(&self.action[i * ad..(i + 1) * ad]);
            r.push(self.reward[i]);
            o2.extend_from_slice(&self.next_obs[i * od..(i + 1) * od]);
            d.push(self.not_done[i]);
        }
        let n = n as i64;
        TransitionBatch {
            obs: Tensor::from_slice(&o).view([n, od as i64]),
            action: Tensor::from_slice(&a).view([n, ad as i64]),
            reward_hat: Tensor::from_slice(&r),
            next_obs: Tensor::from_slice(&o2).view([n, od as i64]),
            not_done: Tensor::from_slice(&d),
        }
    }
}

fn phase(step: u64, len: u64) -> String {
    let k = |x: u64| if x % 1000 == 0 { format!("{}k", x / 1000) } else { x.to_string() };
    let a = step / len * len;
    format!("sac-{}-{}", if a == 0 { "0".into() } else { k(a) }, k(a + len))
}

/// Where a collection's checkpoint lives: `OUTPUT.sac-checkpoint/` beside the output.
fn checkpoint_dir(output: &std::path::Path) -> PathBuf {
    let name = output.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "store".into());
    output.with_file_name(format!("{name}.sac-checkpoint"))
}

/// Writes the checkpoint so that a kill at any moment leaves a whole one in `dir`: the
/// tensors first, under a name of their own step, then `state.json`, which names them,
/// renamed over the old one (the commit point); the tensors it no longer names go after it.
/// (Before commit 6a08e25 the checkpoint was a directory renamed over the old one, which a kill
/// between its two renames would have left with no checkpoint at all.)
fn save_checkpoint(dir: &std::path::Path, state: &serde_json::Value, tensors: Vec<(String, Tensor)>) -> Result<()> {
    let cannot = |what: &str, p: &std::path::Path| format!("cannot {what} '{}'", p.display());
    std::fs::create_dir_all(dir).with_context(|| cannot("create", dir))?;
    let name = format!("state-{:010}.safetensors", state["step"].as_u64().unwrap_or(0));
    let (file, tmp) = (dir.join(&name), dir.join(format!("{name}.tmp")));
    let refs: Vec<(&str, &Tensor)> = tensors.iter().map(|(n, t)| (n.as_str(), t)).collect();
    Tensor::write_safetensors(&refs, &tmp).with_context(|| cannot("write", &tmp))?;
    std::fs::rename(&tmp, &file).with_context(|| cannot("write", &file))?;
    let mut state = state.clone();
    state["tensors"] = name.clone().into();
    let (json, tmp) = (dir.join("state.json"), dir.join("state.json.tmp"));
    std::fs::write(&tmp, serde_json::to_string_pretty(&state)?).with_context(|| cannot("write", &tmp))?;
    std::fs::rename(&tmp, &json).with_context(|| cannot("write", &json))?;
    for e in std::fs::read_dir(dir).with_context(|| cannot("read", dir))?.flatten() {
        // and what a killed write left (this one's are renamed by now)
        if e.file_name().to_str().is_some_and(|n| (n.ends_with(".safetensors") && n != name) || n.ends_with(".tmp")) {
            let _ = std::fs::remove_file(e.path());
        }
    }
    Ok(())
}

/// The tensors file a checkpoint's `state.json` names (`state.safetensors` in those written
/// before it named one), a plain file name in the checkpoint's directory.
fn checkpoint_tensors(state: &serde_json::Value) -> std::result::Result<&str, String> {
    match state.get("tensors") {
        None => Ok("state.safetensors"),
        Some(v) => v.as_str().filter(|n| !n.is_empty() && std::path::Path::new(n).file_name().and_then(|f| f.to_str()) == Some(*n)).ok_or_else(|| format!("bad 'tensors': {v}")),
    }
}

pub fn run(a: CollectArgs, quiet: bool) -> Result<()> {
    let CollectRecipe::SacReplay = a.recipe;
    if a.steps == 0 || a.batch == 0 || a.phase_steps == 0 || a.hidden.iter().any(|&h| h <= 0) {
        bail!("--steps, --batch, --phase-steps and every --hidden width must be at least 1");
    }
    if !(a.lr > 0.0 && a.lr.is_finite()) || !(0.0..=1.0).contains(&a.gamma) {
        bail!("--lr must be a positive number and --gamma in [0, 1]");
    }
    pbrl_store::check_output_path(&a.output, a.force)?;
    let ckpt = checkpoint_dir(&a.output);
    if a.resume && !ckpt.join("state.json").is_file() {
        bail!("{}: nothing to resume (no checkpoint)", ckpt.display());
    }
    let family = a.env.split_once(':').map(|(f, _)| f).unwrap_or("");
    if family != "metaworld" && family != "dmc" {
        bail!("environment '{}' is not metaworld:TASK-v3 or dmc:DOMAIN-TASK", a.env);
    }
    // One collection per checkpoint: a second one resuming from it (two runners, or a runner
    // and a hand-started `--resume`) would write its checkpoints over the first's. Claimed at
    // the start when it exists, else when the first checkpoint is written, so that a
    // collection stopped before then leaves nothing.
    let claim = |ckpt: &std::path::Path| pbrl_store::DirLock::acquire(ckpt, "another collection");
    let mut claimed = if ckpt.is_dir() { Some(claim(&ckpt)?) } else { None };
    pbrl_learn::configure_cpu(a.threads, a.flush_denormals)?;
    tch::manual_seed(a.seed as i64);
    let loc = BridgeLocation::find()?;
    let mut env = Bridge::spawn(&loc, &a.env, a.seed).with_context(|| format!("failed to start the simulator for '{}'", a.env))?;
    let (od, ad) = (env.info.obs_dim, env.info.action_dim);
    let cfg = SacConfig { gamma: a.gamma, lr: a.lr, hidden: a.hidden.clone(), batch: a.batch, seed: a.seed, ..Default::default() };
    let mut sac = Sac::new(od, ad, cfg.clone(), Device::Cpu)?;
    let sim_state = if a.sim_state {
        Some(env.info.sim_state().with_context(|| format!("{}: the simulator reports no state to record", a.env))?)
    } else {
        None
    };
    let state_dim = sim_state.as_ref().map_or(0, |s| s.dim);
    let opts = StoreWriterOptions::new(od, ad).with_env(Some(a.env.clone())).with_force(a.force).with_sim_state(sim_state);
    let mut writer = StoreWriter::create(&a.output, opts).with_context(|| format!("failed to create '{}'", a.output.display()))?;
    let bar = pbrl_cli::bar(a.steps, "{spinner} SAC [{bar:30}] {pos}/{len} steps ({per_sec}, {eta}) {msg}", quiet || a.json);
    let started = std::time::Instant::now();
    let log_lines = !quiet && !a.json && !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut rng = Rng::new(a.seed ^ 0x5AC0_5AC0_5AC0_5AC0);
    let mut replay = Replay { od, ad, obs: Vec::new(), action: Vec::new(), reward: Vec::new(), next_obs: Vec::new(), not_done: Vec::new(), truncated: Vec::new(), success: Vec::new(), state_dim, sim_state: Vec::new() };
    let metaworld = family == "metaworld";
    let mut episode_id = 0u64;
    // (source, first row, length) of every finished episode
    let mut finished: Vec<(String, usize, usize)> = Vec::new();
    let (mut curve, mut last): (Vec<EvalPoint>, Option<SacMetrics>) = (Vec::new(), None);
    let mut updates = 0u64;
    let mut start = 0u64;
    let mut flags = serde_json::json!({"env": a.env, "seed": a.seed, "steps": a.steps, "warmup": a.warmup, "batch": a.batch, "hidden": a.hidden, "lr": a.lr, "gamma": a.gamma, "eval_every": a.eval_every, "eval_episodes": a.eval_episodes, "phase_steps": a.phase_steps, "checkpoint_every": a.checkpoint_every, "threads": a.threads, "output_kind": format!("{:?}", pbrl_store::StoreKind::for_output(&a.output))});
    // only when on, so that checkpoints made before the flag existed still resume
    if a.flush_denormals {
        flags["flush_denormals"] = true.into();
    }
    if a.sim_state {
        flags["sim_state"] = true.into();
    }
    let mut reset_seed = rng.next_u64() >> 1;
    if a.resume {
        let bad = |m: String| anyhow::anyhow!("{}: corrupt checkpoint ({m})", ckpt.display());
        let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(ckpt.join("state.json")).with_context(|| format!("cannot read '{}'", ckpt.display()))?).map_err(|e| bad(e.to_string()))?;
        if state["flags"] != flags {
            bail!("{}: --resume with different flags than the checkpointed collection", ckpt.display());
        }
        let tensors: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(ckpt.join(checkpoint_tensors(&state).map_err(bad)?)).map_err(|e| bad(e.to_string()))?.into_iter().collect();
        let num = |k: &str| state[k].as_u64().ok_or_else(|| bad(format!("no '{k}'")));
        start = num("step")?;
        (episode_id, updates, reset_seed) = (num("episode_id")?, num("updates")?, num("reset_seed")?);
        rng = serde_json::from_value(state["rng"].clone()).map_err(|e| bad(e.to_string()))?;
        let steps: Vec<i64> = state["adam_steps"].as_array().map(|v| v.iter().filter_map(|x| x.as_i64()).collect()).unwrap_or_default();
        let steps: [i64; 3] = steps.try_into().map_err(|_| bad("adam_steps".into()))?;
        sac.restore(&tensors, steps).map_err(bad)?;
        replay.restore(&tensors, start as usize).map_err(|e| bad(e.to_string()))?;
        for e in state["episodes"].as_array().ok_or_else(|| bad("no 'episodes'".into()))? {
            let (src, first, len) = (e[0].as_str(), e[1].as_u64(), e[2].as_u64());
            let (Some(src), Some(first), Some(len)) = (src, first, len) else { return Err(bad("episodes".into())) };
            finished.push((src.to_string(), first as usize, len as usize));
        }
        for p in state["eval"].as_array().ok_or_else(|| bad("no 'eval'".into()))? {
            let (Some(step), Some(sr), Some(mr)) = (p[0].as_u64(), p[1].as_u64(), p[2].as_u64()) else { return Err(bad("eval".into())) };
            curve.push(EvalPoint { step, success_rate: f64::from_bits(sr), mean_return: f64::from_bits(mr) });
        }
        for (i, (src, first, len)) in finished.iter().enumerate() {
            writer.write_episode(&replay.episode(i as u64, src, *first, *len, metaworld)).with_context(|| format!("failed to write '{}'", a.output.display()))?;
        }
        bar.set_position(start);
    }
    let mut obs = env.reset(reset_seed, true)?;
    // the running episode's first row; at its end it is written from the replay buffer
    let mut ep_start = start as usize;
    let mut next_checkpoint = if a.checkpoint_every > 0 { (start / a.checkpoint_every + 1) * a.checkpoint_every } else { u64::MAX };
    let eval = |sac: &Sac, step: u64| -> Result<EvalPoint> {
        let r = pbrl_sim::collect::evaluate(&loc, &a.env, a.eval_episodes, a.seed ^ 0xE7A1, &mut |_, o: &[f32]| {
            let x = Tensor::from_slice(o).view([1, od as i64]);
            Ok(Vec::<f32>::try_from(sac.mean_action(&x).view([-1])).expect("f32 actions"))
        })?;
        Ok(EvalPoint { step, success_rate: r.success_rate, mean_return: r.mean_return })
    };
    for step in start..a.steps {
        let mut episode_ended = false;
        let action: Vec<f32> = if step < a.warmup {
            (0..ad).map(|_| (2.0 * rng.unit() - 1.0) as f32).collect()
        } else {
            let x = Tensor::from_slice(&obs).view([1, od as i64]);
            let eps: Vec<f32> = (0..ad).map(|_| rng.normal() as f32).collect();
            Vec::<f32>::try_from(sac.sample(&x, &Tensor::from_slice(&eps).view([1, ad as i64])).action.view([-1]))?
        };
        if state_dim > 0 {
            let s = env.state()?; // at s_t, before a_t
            replay.sim_state.extend_from_slice(&s);
        }
        let r = env.step(&action)?;
        // a budget ending mid-episode is a time-limit cut, recorded as a truncation
        let truncated = r.truncated || (step + 1 == a.steps && !r.terminated);
        replay.push(&obs, &action, r.reward, &r.obs, r.terminated, truncated, r.success);
        obs = r.obs;
        if r.terminated || truncated {
            let (source, len) = (phase(ep_start as u64, a.phase_steps), step as usize + 1 - ep_start);
            writer.write_episode(&replay.episode(episode_id, &source, ep_start, len, metaworld)).with_context(|| format!("failed to write '{}'", a.output.display()))?;
            finished.push((source, ep_start, len));
            ep_start = step as usize + 1;
            episode_id += 1;
            episode_ended = true;
            reset_seed = rng.next_u64() >> 1;
            obs = env.reset(reset_seed, true)?;
        }
        if step + 1 >= a.warmup {
            let batch = replay.sample(&mut rng, a.batch);
            last = Some(sac.update(&batch));
            updates += 1;
        }
        let done = step + 1;
        if (a.eval_every > 0 && done % a.eval_every == 0) || done == a.steps {
            if curve.last().is_none_or(|p: &EvalPoint| p.step != done) {
                let p = eval(&sac, done)?;
                bar.set_message(format!("eval success {:.2} return {:.1}", p.success_rate, p.mean_return));
                if log_lines {
                    // no bar is drawn into a log file: one line per evaluation instead
                    let secs = started.elapsed().as_secs_f64();
                    pbrl_cli::errln!("step {done}/{}: eval success {:.2} return {:.1} ({:.0} s, {:.1} steps/s)", a.steps, p.success_rate, p.mean_return, secs, (done - start) as f64 / secs.max(1e-9));
                }
                curve.push(p);
            }
        }
        bar.inc(1);
        // Only at an episode's start can the simulator be put back where it was (by its
        // reset seed); the rest of the state is the agent's, the buffer's and the generator's.
        if episode_ended && done >= next_checkpoint && done < a.steps {
            let (mut tensors, adam_steps) = sac.checkpoint();
            tensors.extend(replay.tensors());
            let state = serde_json::json!({
                "flags": flags, "step": done, "episode_id": episode_id, "updates": updates, "reset_seed": reset_seed,
                "rng": serde_json::to_value(&rng)?, "adam_steps": adam_steps,
                "episodes": finished.iter().map(|(s, f, l)| serde_json::json!([s, f, l])).collect::<Vec<_>>(),
                // as bits: serde_json's float parsing is not exact in the last digit
                "eval": curve.iter().map(|p| serde_json::json!([p.step, p.success_rate.to_bits(), p.mean_return.to_bits()])).collect::<Vec<_>>(),
            });
            if claimed.is_none() {
                claimed = Some(claim(&ckpt)?);
            }
            save_checkpoint(&ckpt, &state, tensors)?;
            next_checkpoint = (done / a.checkpoint_every + 1) * a.checkpoint_every;
        }
    }
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let summary = serde_json::json!({
        "env": a.env, "steps": a.steps, "episodes": episode_id, "updates": updates, "warmup": a.warmup, "threads": a.threads, "flush_denormals": a.flush_denormals,
        "config": cfg, "eval": curve.iter().map(|p| serde_json::json!({"step": p.step, "success_rate": p.success_rate, "mean_return": p.mean_return})).collect::<Vec<_>>(), "final": last, "wall_seconds": wall,
    });
    writer.set_extra("sac", summary.clone());
    writer.finish().with_context(|| format!("failed to finish '{}'", a.output.display()))?;
    let _ = std::fs::remove_dir_all(&ckpt);
    drop(claimed);
    if a.json {
        outln!("{}", serde_json::to_string(&summary)?);
    } else if !quiet {
        let p = curve.last();
        outln!(
            "wrote {} ({} episodes, {} transitions, {:.0} s): final evaluation success {:.2}, return {:.1}",
            a.output.display(),
            episode_id,
            a.steps,
            wall,
            p.map_or(f64::NAN, |p| p.success_rate),
            p.map_or(f64::NAN, |p| p.mean_return)
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn phases_are_labelled_by_their_start() {
        assert_eq!(super::phase(0, 100_000), "sac-0-100k");
        assert_eq!(super::phase(99_999, 100_000), "sac-0-100k");
        assert_eq!(super::phase(250_000, 100_000), "sac-200k-300k");
        assert_eq!(super::phase(1500, 1000), "sac-1k-2k");
        assert_eq!(super::phase(10, 250), "sac-0-250");
    }

    #[test]
    fn a_checkpoint_leaves_its_state_and_its_tensors_only() {
        let dir = tempfile::tempdir().unwrap();
        let ckpt = dir.path().join("x.sac-checkpoint");
        std::fs::create_dir_all(&ckpt).unwrap();
        // an older checkpoint's tensors (both formats) and a write a kill cut short
        for stale in ["state.safetensors", "state-0000001000.safetensors", "state-0000001500.safetensors.tmp"] {
            std::fs::write(ckpt.join(stale), "old").unwrap();
        }
        let t = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        super::save_checkpoint(&ckpt, &serde_json::json!({ "step": 2000 }), vec![("w".into(), t.shallow_clone())]).unwrap();
        let mut names: Vec<String> = std::fs::read_dir(&ckpt).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        names.sort();
        assert_eq!(names, ["state-0000002000.safetensors", "state.json"]);
        let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(ckpt.join("state.json")).unwrap()).unwrap();
        assert_eq!((state["step"].as_u64(), super::checkpoint_tensors(&state)), (Some(2000), Ok("state-0000002000.safetensors")));
        let read = tch::Tensor::read_safetensors(ckpt.join("state-0000002000.safetensors")).unwrap();
        assert_eq!((read[0].0.as_str(), read[0].1.equal(&t)), ("w", true));
        // the name is a file of that directory, or the checkpoint is corrupt
        for bad in [serde_json::json!({ "tensors": "../x.safetensors" }), serde_json::json!({ "tensors": "" }), serde_json::json!({ "tensors": 3 })] {
            assert!(super::checkpoint_tensors(&bad).is_err(), "{bad}");
        }
        assert_eq!(super::checkpoint_tensors(&serde_json::json!({ "step": 1 })), Ok("state.safetensors"));
    }
}
