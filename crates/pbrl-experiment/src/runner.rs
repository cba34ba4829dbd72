//! Runs a plan's jobs through the `pbrl-data` and `pbrl` binaries, skipping what is done.
//!
//! Every stage writes its output atomically (the binaries do), so "done" is "the output
//! exists": a dataset store, a preference set, a reward model, a run's `result.json`. A run
//! killed mid-way has checkpoints and no `result.json`; it is continued with `--resume`.
use crate::plan::{Layout, Plan, RewardJob, RunJob};
use crate::{write_atomic, Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// The binaries a plan drives.
#[derive(Debug, Clone)]
pub struct Tools {
    /// `pbrl-data` (collect, pairs).
    pub pbrl_data: PathBuf,
    /// `pbrl` (train reward, train iql|pvo).
    pub pbrl: PathBuf,
}

/// One evaluation point of a run.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EvalPoint {
    /// Gradient steps done.
    pub step: u64,
    /// Success rate (Meta-World).
    pub success: f64,
    /// Mean return.
    pub episode_return: f64,
}

/// What a finished run left, as `RUN_DIR/result.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunResult {
    /// Dataset name.
    pub dataset: String,
    /// Evaluation environment.
    pub env: String,
    /// Label count.
    pub labels: usize,
    /// `iql` or `pvo`.
    pub algorithm: String,
    /// Seed.
    pub seed: u64,
    /// Gradient steps.
    pub steps: u64,
    /// Success rate at the last evaluation (after the last step).
    pub final_success: f64,
    /// Best success rate over the evaluations.
    pub best_success: f64,
    /// Mean return at the last evaluation.
    pub final_return: f64,
    /// Best mean return over the evaluations.
    pub best_return: f64,
    /// Held-out preference accuracy of the run's reward model.
    pub reward_heldout_accuracy: Option<f64>,
    /// Seconds the training process of this run took (the last part only when resumed;
    /// estimated from its logged steps/s when it finished while no runner was there).
    pub wall_seconds: f64,
    /// Whether the run was continued from a checkpoint.
    pub resumed: bool,
    /// Every evaluation, in step order.
    pub curve: Vec<EvalPoint>,
}

/// Evaluations logged in a run's `metrics.jsonl`.
pub fn read_curve(run_dir: &Path) -> Result<Vec<EvalPoint>> {
    let path = run_dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::Io(path.clone(), e))?;
    let mut curve = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| Error::Run(format!("{}:{}: {e}", path.display(), i + 1)))?;
        if let (Some(step), Some(success), Some(ret)) = (v["step"].as_u64(), v["eval_success"].as_f64(), v["eval_return"].as_f64()) {
            curve.push(EvalPoint { step, success, episode_return: ret });
        }
    }
    Ok(curve)
}

/// The last `steps_per_second` a run's `metrics.jsonl` logged (that of its last process).
fn last_steps_per_second(run_dir: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(run_dir.join("metrics.jsonl")).ok()?;
    text.lines().rev().find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()?["steps_per_second"].as_f64())
}

/// Runs a child to completion; its stderr's last line is the error when it fails.
fn run_child(what: &str, cmd: &mut Command) -> Result<String> {
    let o = cmd.output().map_err(|e| Error::Run(format!("{what}: cannot start {:?}: {e}", cmd.get_program())))?;
    if !o.status.success() {
        let err = String::from_utf8_lossy(&o.stderr);
        let last = err.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("(no message)");
        return Err(Error::Run(format!("{what}: {last}")));
    }
    Ok(String::from_utf8_lossy(&o.stdout).into_owned())
}

/// What a call of [`execute`] did.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Executed {
    /// Jobs run (collections, reward models, training runs).
    pub ran: usize,
    /// Jobs skipped because their output was there.
    pub skipped: usize,
}

/// Runs `plan` into `layout`: datasets one after the other, then reward models and
/// training runs, each `plan.parallel` at a time. `log` gets one line per job.
pub fn execute(plan: &Plan, layout: &Layout, tools: &Tools, log: &(dyn Fn(&str) + Sync)) -> Result<Executed> {
    for (i, d) in plan.datasets.iter().enumerate() {
        let store = layout.store(plan, i);
        if d.collect.is_none() && !store.exists() {
            return Err(Error::Plan(format!("dataset '{}': store {} does not exist", d.name, store.display())));
        }
    }
    // One runner per output: two would run the same jobs into the same run directories.
    let _lock = pbrl_store::DirLock::acquire(&layout.root, "another experiment runner").map_err(|e| Error::Run(e.to_string()))?;
    for sub in ["datasets", "prefs", "reward", "runs"] {
        let p = layout.root.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| Error::Io(p, e))?;
    }
    let threads = plan.threads().to_string();
    let ran = AtomicUsize::new(0);
    let skipped = AtomicUsize::new(0);

    // Datasets: a collection uses the cores itself (--workers).
    for (i, d) in plan.datasets.iter().enumerate() {
        let store = layout.store(plan, i);
        if store.exists() {
            skipped.fetch_add(1, Ordering::Relaxed);
            log(&format!("skip    dataset {} ({} exists)", d.name, store.display()));
        } else if let Some(c) = &d.collect {
            log(&format!("collect dataset {} ({} on {})", d.name, c.recipe, d.env));
            let t = Instant::now();
            let mut cmd;
            if c.recipe == crate::plan::SAC_REPLAY {
                // online SAC: one process, all the threads the plan's jobs would use; resumes
                // from its own checkpoint when a runner was killed during it
                cmd = Command::new(&tools.pbrl);
                let threads = (plan.parallel * plan.threads()).max(1);
                cmd.args(["collect", "--env", &d.env, "--recipe", &c.recipe, "--steps", &c.steps.unwrap_or(0).to_string(), "--seed", &c.seed.to_string(), "--threads", &threads.to_string(), "-q", "-o"]).arg(&store);
                let name = store.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                if store.with_file_name(format!("{name}.sac-checkpoint")).join("state.json").is_file() {
                    cmd.arg("--resume");
                }
            } else {
                cmd = Command::new(&tools.pbrl_data);
                cmd.args(["collect", "--env", &d.env, "--recipe", &c.recipe, "--seed", &c.seed.to_string(), "--workers", &plan.parallel.max(plan.threads()).to_string(), "-q", "-o"]).arg(&store);
                if let Some(n) = c.episodes {
                    cmd.args(["--episodes", &n.to_string()]);
                }
            }
            cmd.args(&c.args);
            run_child(&format!("collect {}", d.name), &mut cmd)?;
            ran.fetch_add(1, Ordering::Relaxed);
            log(&format!("done    dataset {} in {:.0} s", d.name, t.elapsed().as_secs_f64()));
        }
    }

    let reward_jobs = plan.reward_jobs();
    let total = reward_jobs.len();
    pool(plan.parallel, reward_jobs, &|k, j: RewardJob| {
        let name = &plan.datasets[j.dataset].name;
        let (store, prefs, reward) = (layout.store(plan, j.dataset), layout.prefs(plan, &j), layout.reward(plan, &j));
        let what = format!("[{}/{total}] reward {name} L{} s{}", k + 1, j.labels, j.seed);
        if reward.exists() {
            skipped.fetch_add(1, Ordering::Relaxed);
            log(&format!("skip    {what}"));
            return Ok(());
        }
        let t = Instant::now();
        if !prefs.exists() {
            let mut cmd = Command::new(&tools.pbrl_data);
            cmd.arg("pairs").arg(&store).args(["-n", &j.labels.to_string(), "--segment-len", &plan.segment_len.to_string(), "--teacher", &plan.teacher, "--seed", &j.seed.to_string(), "-q"]).args(&plan.pairs_args).arg("-o").arg(&prefs);
            run_child(&what, &mut cmd)?;
        }
        let mut cmd = Command::new(&tools.pbrl);
        cmd.args(["train", "reward", "--store"]).arg(&store).arg("--prefs").arg(&prefs).args(["--epochs", &plan.reward_epochs.to_string(), "--seed", &j.seed.to_string(), "--threads", &threads, "-q"]).args(&plan.reward_args).arg("-o").arg(&reward);
        run_child(&what, &mut cmd)?;
        ran.fetch_add(1, Ordering::Relaxed);
        log(&format!("done    {what} in {:.0} s", t.elapsed().as_secs_f64()));
        Ok(())
    })?;

    let run_jobs = plan.run_jobs();
    let total = run_jobs.len();
    pool(plan.parallel, run_jobs, &|k, j: RunJob| {
        let d = &plan.datasets[j.reward.dataset];
        let dir = layout.run_dir(plan, &j);
        let what = format!("[{}/{total}] train {}", k + 1, Layout::run_name(plan, &j));
        if dir.join("result.json").exists() {
            skipped.fetch_add(1, Ordering::Relaxed);
            log(&format!("skip    {what}"));
            return Ok(());
        }
        // A run whose training finished while its runner was stopped: report it as it is.
        let finished = dir.join("policy.json").exists() && read_curve(&dir).ok().and_then(|c| c.last().map(|p| p.step)) == Some(plan.steps as u64);
        let resumed = dir.join("checkpoint.json").exists();
        let (store, reward) = (layout.store(plan, j.reward.dataset), layout.reward(plan, &j.reward));
        let mut cmd = Command::new(&tools.pbrl);
        cmd.args(["train", j.algorithm.algorithm.name(), "--store"]).arg(&store).arg("--reward").arg(&reward);
        cmd.args(["--steps", &plan.steps.to_string(), "--seed", &j.reward.seed.to_string(), "--threads", &threads]);
        cmd.args(["--eval", &d.env, "--eval-every", &plan.eval_every.to_string(), "--eval-episodes", &plan.eval_episodes.to_string()]);
        cmd.args(["--checkpoint-every", &plan.eval_every.to_string(), "--log-every", &plan.eval_every.min(1000).to_string(), "-q"]);
        cmd.args(&plan.train_args).args(&j.algorithm.args).arg("-o").arg(&dir);
        if resumed {
            cmd.arg("--resume");
        } else if dir.exists() {
            cmd.arg("--force");
        }
        let wall = if finished {
            log(&format!("collect {what} (finished while no runner was there)"));
            last_steps_per_second(&dir).map(|sps| plan.steps as f64 / sps).unwrap_or(0.0)
        } else {
            log(&format!("{:<7} {what}", if resumed { "resume" } else { "run" }));
            let t = Instant::now();
            run_child(&what, &mut cmd)?;
            t.elapsed().as_secs_f64()
        };
        let curve = read_curve(&dir)?;
        let last = curve.last().cloned().ok_or_else(|| Error::Run(format!("{what}: no evaluation in {}", dir.join("metrics.jsonl").display())))?;
        let reward_json = layout.reward(plan, &j.reward).with_extension("json");
        let accuracy = std::fs::read_to_string(&reward_json).ok().and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok()).and_then(|v| v["report"]["heldout_accuracy"].as_f64());
        let result = RunResult {
            dataset: d.name.clone(),
            env: d.env.clone(),
            labels: j.reward.labels,
            algorithm: j.algorithm.name().into(),
            seed: j.reward.seed,
            steps: last.step,
            final_success: last.success,
            best_success: curve.iter().map(|p| p.success).fold(f64::NEG_INFINITY, f64::max),
            final_return: last.episode_return,
            best_return: curve.iter().map(|p| p.episode_return).fold(f64::NEG_INFINITY, f64::max),
            reward_heldout_accuracy: accuracy,
            wall_seconds: wall,
            resumed,
            curve,
        };
        write_atomic(&dir.join("result.json"), serde_json::to_string_pretty(&result).expect("serialisable"))?;
        ran.fetch_add(1, Ordering::Relaxed);
        log(&format!("done    {what}: final success {:.2}, best {:.2}, return {:.1} ({wall:.0} s)", result.final_success, result.best_success, result.final_return));
        Ok(())
    })?;
    Ok(Executed { ran: ran.into_inner(), skipped: skipped.into_inner() })
}

/// Runs `jobs` on `workers` threads; the first failure stops new jobs from starting and is
/// returned once the running ones have finished.
fn pool<J: Send>(workers: usize, jobs: Vec<J>, work: &(dyn Fn(usize, J) -> Result<()> + Sync)) -> Result<()> {
    let queue = Mutex::new(jobs.into_iter().enumerate().collect::<VecDeque<_>>());
    let failed = AtomicBool::new(false);
    let first_error = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..workers.max(1) {
            s.spawn(|| loop {
                if failed.load(Ordering::SeqCst) {
                    return;
                }
                let Some((k, job)) = queue.lock().expect("queue").pop_front() else { return };
                if let Err(e) = work(k, job) {
                    failed.store(true, Ordering::SeqCst);
                    first_error.lock().expect("error slot").get_or_insert(e);
                }
            });
        }
    });
    match first_error.into_inner().expect("error slot") {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// The finished runs of `plan` found under `layout`, in plan order.
pub fn finished_runs(plan: &Plan, layout: &Layout) -> Result<Vec<RunResult>> {
    let mut v = Vec::new();
    for j in plan.run_jobs() {
        let p = layout.run_dir(plan, &j).join("result.json");
        if p.exists() {
            let text = std::fs::read_to_string(&p).map_err(|e| Error::Io(p.clone(), e))?;
            v.push(serde_json::from_str(&text).map_err(|e| Error::Run(format!("{}: {e}", p.display())))?);
        }
    }
    Ok(v)
}
