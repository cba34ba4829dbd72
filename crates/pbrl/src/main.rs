//! `pbrl`: training on pbrl stores. Thin: flags here, the work in `pbrl-learn`.

/// `println!` that ends the process quietly (exit 0) when stdout is a closed pipe (`| head`),
/// where `println!` would panic; SIGPIPE stays ignored, as the simulator bridge's pipes need.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if writeln!(std::io::stdout(), $($arg)*).is_err() {
            pbrl_store::remove_pending_outputs();
            std::process::exit(0);
        }
    }};
}

mod collect_sac;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use pbrl_learn::reward::{self, RewardConfig, RewardEnsemble, RewardModelFile};
use pbrl_store::StoreReader;
use std::path::PathBuf;
use std::process::ExitCode;

/// Offline preference-based RL: reward models from preference labels, PVO and IQL on
/// them, evaluation in the simulators, and experiment grids.
#[derive(Parser)]
#[command(name = "pbrl", version, about, long_about = None, propagate_version = true)]
struct Cli {
    /// Print less (no progress bars).
    #[arg(short, long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a model.
    #[command(subcommand)]
    Train(Train),
    /// Evaluate a policy in the real simulator (Meta-World success rate, DMControl return).
    Eval(EvalArgs),
    /// Run a plan: datasets x label counts x algorithms x seeds, from collection through
    /// pairs, reward model, training and evaluation; resumable; writes results.csv,
    /// results.md and plots/DATASET.png.
    Experiment(ExperimentArgs),
    /// Collect a dataset by training an agent online in the real simulator: --recipe
    /// sac-replay writes the whole replay buffer of SAC (Haarnoja et al. 2018, automatic
    /// entropy tuning), in collection order, as a store (medium-replay data, paper Tables 3
    /// and 5); each episode's source is the training phase it started in.
    Collect(collect_sac::CollectArgs),
    /// Draw runs' health as one PNG: evaluation success beside the Q loss, Q/V levels and
    /// spreads, advantage spread, capped AWR weights, value alignment residual and policy
    /// log std, read from each RUN_DIR/metrics.jsonl; and print a summary per run, with
    /// "Q left": the step at which the mean target Q left the range [min(r, 0), max(r, 0)] /
    /// (1 − γ) that every value of the run's scaled r̂ lies in (from RUN_DIR/config.json; by
    /// more than 10 % of its width), i.e. where the critic diverged.
    Report(ReportArgs),
}

/// Flags of `pbrl report`.
#[derive(Args)]
struct ReportArgs {
    /// Run directories (each with metrics.jsonl), one line each in every panel.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Output PNG.
    #[arg(short, long, default_value = "health.png")]
    output: PathBuf,
    /// Title (default: the run directories' names).
    #[arg(long)]
    title: Option<String>,
    /// Print each run's stability summary as JSON on stdout.
    #[arg(long)]
    json: bool,
}

fn report(a: ReportArgs) -> Result<()> {
    if a.output.extension().and_then(|e| e.to_str()) != Some("png") {
        bail!("{}: the output must end in .png", a.output.display());
    }
    let runs = a.runs.iter().map(|d| pbrl_experiment::health::read_run(d).with_context(|| format!("failed to read run '{}'", d.display()))).collect::<Result<Vec<_>>>()?;
    let title = a.title.unwrap_or_else(|| runs.iter().map(|r| r.label.as_str()).collect::<Vec<_>>().join(", "));
    let path = pbrl_experiment::health::draw(&runs, &title, &a.output)?;
    let health: Vec<_> = runs.iter().map(pbrl_experiment::health::health).collect();
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "plot": path, "runs": health }))?);
        return Ok(());
    }
    let f = |v: Option<f64>, prec: usize| v.map(|x| format!("{x:.prec$}")).unwrap_or_else(|| "-".into());
    // "Q left": the step at which the mean target Q left the range every value of the run's
    // reward lies in (health::value_bounds), "-" if it never did, blank without a config
    let left = |h: &pbrl_experiment::health::Health| match (h.value_bounds, h.q_left_bounds_at) {
        (None, _) => String::new(),
        (Some(_), None) => "-".into(),
        (Some(_), Some(step)) => format!("{step:.0}"),
    };
    outln!("{:<40} {:>7} {:>6} {:>6} {:>10} {:>9} {:>10} {:>7} {:>7} {:>9} {:>9} {:>17} {:>7}", "run", "steps", "final", "best", "loss@10k", "max/10k", "loss@end", "capped", "adv std", "loss/varQ", "adv/stdQ", "Q mean min..max", "Q left");
    for h in &health {
        outln!(
            "{:<40} {:>7} {:>6} {:>6} {:>10} {:>9} {:>10} {:>7} {:>7} {:>9} {:>9} {:>17} {:>7}",
            h.run,
            h.steps,
            f(h.final_success, 2),
            f(h.best_success, 2),
            f(h.q_loss_at_10k, 3),
            f(h.q_loss_max_ratio_after_10k, 2),
            f(h.final_q_loss, 3),
            f(h.final_weight_capped, 3),
            f(h.final_adv_std, 3),
            f(h.final_q_loss_per_q_var, 4),
            f(h.final_adv_std_per_q_std, 4),
            h.q_mean_range.map(|[lo, hi]| format!("{lo:.1}..{hi:.1}")).unwrap_or_else(|| "-".into()),
            left(h)
        );
    }
    eprintln!("wrote {} ({} runs)", path.display(), runs.len());
    Ok(())
}

/// Flags of `pbrl experiment`.
#[derive(Args)]
#[command(after_long_help = PLAN_HELP)]
struct ExperimentArgs {
    /// The plan (TOML; see experiments/ for examples). Relative store paths are relative to it; a store may be in a bucket (store = "s3://BUCKET/PATH").
    plan: PathBuf,
    /// Output directory: datasets/, prefs/, reward/, runs/, results.csv, curves.csv,
    /// results.md, plots/ (and reference.csv for a plan with [[reference]] tables). Running
    /// again continues: finished stages are skipped, interrupted runs resumed.
    #[arg(short, long)]
    output: PathBuf,
    /// Keep a durable copy of the results in DIR (e.g. under docs/, committed): each finished
    /// run's result.json, metrics.jsonl and config.json in DIR/runs/RUN/, and the report.
    /// Runs found there are restored instead of run, so a grid can be continued on a fresh
    /// machine; the datasets and reward models only finished runs used are not rebuilt.
    #[arg(long, value_name = "DIR")]
    archive: Option<PathBuf>,
    /// Only write the report from the runs finished so far.
    #[arg(long)]
    report_only: bool,
    /// Run only these algorithms of the plan (names from its `algorithms`, comma-separated),
    /// e.g. to run the cells that matter first; the report still covers the whole plan.
    #[arg(long, value_delimiter = ',')]
    algorithms: Vec<String>,
    /// Run only these datasets of the plan (names, comma-separated).
    #[arg(long, value_delimiter = ',')]
    datasets: Vec<String>,
    /// Run only these seeds of the plan (comma-separated).
    #[arg(long, value_delimiter = ',')]
    seeds: Vec<u64>,
    /// Print the report's summary as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Run the grid on a Ray cluster (`HOST:PORT` of its head, or `auto`): every stage a Ray
    /// task running the same command as here (`--job`), with the stage's cores as its
    /// resource request; outputs on storage the workers share. Driven by
    /// tools/ray_experiment.py in tools/.venv-ray (`PBRL_RAY_PYTHON` to use another Python).
    #[arg(long, value_name = "ADDRESS", conflicts_with_all = ["report_only", "list_jobs", "job"])]
    ray: Option<String>,
    /// Print the jobs the unfinished runs need (after restoring the archive), with their
    /// dependencies, cores and, for a collection or run under way, the step of its last
    /// checkpoint, and exit: what a cluster scheduler reads, and how far a runner got (it
    /// works beside a running runner).
    #[arg(long, conflicts_with_all = ["report_only", "job"])]
    list_jobs: bool,
    /// Run only the job with this id (from --list-jobs) and exit, without the output's runner
    /// lock: what each task of a cluster scheduler runs. Its children die with it.
    #[arg(long, value_name = "ID", conflicts_with = "report_only")]
    job: Option<String>,
}

const PLAN_HELP: &str = r#"A plan (every key but the [[dataset]] tables, labels, algorithms and seeds has a default):

  name = "Meta-World medium-expert"
  labels = [500, 1000]              # preference labels per reward model
  algorithms = ["iql", "pvo", "pvo-p64"]   # iql, pvo, xql, td3bc, appo, pac, or a [[variant]]
  seeds = [0, 1, 2]                 # pairs, reward model, training and evaluation seeds
  steps = 6000                      # gradient steps per run (default 250000)
  eval_every = 2000                 # evaluations (and checkpoints); steps must be a multiple
  eval_episodes = 10
  reward_epochs = 100               # default 300
  segment_len = 25
  teacher = "oracle"                # pbrl-data pairs --teacher
  parallel = 2                      # jobs at once (torch threads: 1 each, else 2)
  train_args = ["--log-every", "500"]   # extra flags for every pbrl train AGENT (also reward_args, pairs_args)

  [algorithm_args]                  # extra flags for every run of one algorithm, variants included
  iql = ["--actor-lr-schedule", "constant"]

  [[dataset]]
  name = "drawer-open"
  env = "metaworld:drawer-open-v3"  # where runs are evaluated
  collect = { recipe = "medium-expert", episodes = 600, seed = 0 }   # or: store = "path/to/store"
  # or the replay buffer of online SAC (medium-replay; `pbrl collect`, resumed if killed):
  # collect = { recipe = "sac-replay", steps = 300000, seed = 0, args = ["--warmup", "5000"] }
  # (threads = N pins a collection's threads or workers: a SAC buffer depends on them;
  #  it also takes N of the runner's cores, so two threads = 1 collections run side by side)

  [[dataset]]                       # the episodes of another dataset for which an SQL
  name = "drawer-open-100k"         # predicate over `pbrl-data query`'s episodes holds
  env = "metaworld:drawer-open-v3"  # (pbrl-data filter); a SAC collection's first phases
  filter = { dataset = "drawer-open", where = "source = 'sac-0-100k'" }   # are the replay
                                    # buffer of a shorter one with its recipe and seed
  # (runs = false on a dataset: only what a filter reads; no runs, no row in the report)

  [[variant]]                       # an algorithm with its own flags, under its own name
  name = "pvo-p64"
  algorithm = "pvo"
  args = ["--pairs", "64"]          # after train_args and algorithm_args, so these win

  [[variant]]                       # PVO with a learned transition model (appendix F.1): the
  name = "pvo-model"                # runner fits one per dataset and seed (pbrl train dynamics,
  algorithm = "pvo"                 # flags from dynamics_args) into OUT_DIR/dynamics/
  transition_model = true

  [[variant]]                       # the upper bound: IQL on the store's true reward
  name = "iql-true-reward"          # (--true-reward: no reward model is trained for it;
  algorithm = "iql"                 # its label count is only a name)
  true_reward = true

  [[reference]]                     # published final scores, [mean, std], set beside ours in
  source = "the paper's Table 4"    # results.md ("Beside the published numbers": the
  labels = 1000                     # difference, also in their std) and reference.csv
  cells.drawer-open = { iql = [100.0, 0.0], pvo = [96.0, 8.0] }

Reward models are shared by the algorithms of the same dataset, label count and seed."#;

fn experiment(a: ExperimentArgs, quiet: bool) -> Result<()> {
    use pbrl_experiment::{plan::{Layout, Plan}, runner};
    let plan = Plan::load(&a.plan)?;
    let layout = Layout { root: a.output.clone(), archive: a.archive.clone() };
    let exe = std::env::current_exe().context("cannot locate the pbrl executable")?;
    let pbrl_data = exe.with_file_name(format!("pbrl-data{}", std::env::consts::EXE_SUFFIX));
    if !pbrl_data.is_file() {
        bail!("{}: pbrl-data not found beside pbrl (build the workspace: cargo build --release)", pbrl_data.display());
    }
    let tools = runner::Tools { pbrl_data, pbrl: exe, die_with_runner: a.job.is_some() };
    let t = std::time::Instant::now();
    let log = |line: &str| {
        if !quiet {
            eprintln!("{line}");
        }
    };
    let slice = plan.slice(&a.datasets, &a.algorithms, &a.seeds)?;
    if let Some(id) = &a.job {
        let ran = runner::execute_job(&slice, &layout, &tools, id, &log)?;
        if a.json {
            outln!("{}", serde_json::json!({ "job": id, "ran": ran, "seconds": t.elapsed().as_secs_f64() }));
        }
        return Ok(());
    }
    // the whole plan's archived runs, for the report; the slice's again under execute's lock
    runner::restore_archived(&plan, &layout, &log)?;
    if a.list_jobs {
        let jobs = runner::job_graph(&slice, &layout);
        if a.json {
            outln!("{}", serde_json::to_string_pretty(&jobs)?);
        } else {
            for j in &jobs {
                let at = j.checkpoint.map(|c| format!("; checkpoint at step {} of {}", c.step, c.steps)).unwrap_or_default();
                outln!("{}{} ({} cores{}{}{at})", j.id, if j.done { " done" } else { "" }, j.cpus, if j.deps.is_empty() { "" } else { "; after " }, j.deps.join(", "));
            }
        }
        return Ok(());
    }
    if let Some(address) = &a.ray {
        return experiment_on_ray(&a, address, &tools);
    }
    let executed = if a.report_only { runner::Executed::default() } else { runner::execute(&slice, &layout, &tools, &log)? };
    let report = pbrl_experiment::write_report(&plan, &layout)?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "executed": executed, "report": report, "seconds": t.elapsed().as_secs_f64() }))?);
    } else {
        outln!(
            "{}: {} of {} runs finished ({} jobs run, {} skipped, {:.0} s); wrote {}, {} and {} plots",
            a.output.display(),
            report.runs,
            report.planned,
            executed.ran,
            executed.skipped,
            t.elapsed().as_secs_f64(),
            report.csv.display(),
            report.markdown.display(),
            report.plots.len()
        );
    }
    Ok(())
}

/// `pbrl experiment --ray`: hands the grid to tools/ray_experiment.py, which schedules the
/// `--job` commands on the cluster and writes the report with `--report-only`.
fn experiment_on_ray(a: &ExperimentArgs, address: &str, tools: &pbrl_experiment::runner::Tools) -> Result<()> {
    let bridge = pbrl_sim::bridge::BridgeLocation::find().context("cannot find the tools/ folder of the pbrl checkout")?;
    let tools_dir = bridge.script.parent().map(|p| p.to_path_buf()).unwrap_or_default();
    let script = tools_dir.join("ray_experiment.py");
    let python = std::env::var_os("PBRL_RAY_PYTHON").map(PathBuf::from).unwrap_or_else(|| tools_dir.join(".venv-ray/bin/python"));
    if !python.exists() {
        bail!("{}: no Python with Ray (run tools/setup.sh, or set PBRL_RAY_PYTHON)", python.display());
    }
    let mut cmd = std::process::Command::new(&python);
    cmd.arg(&script).arg(&a.plan).arg("-o").arg(&a.output).args(["--address", address]).arg("--pbrl").arg(&tools.pbrl);
    if let Some(archive) = &a.archive {
        cmd.arg("--archive").arg(archive);
    }
    for (flag, v) in [("--datasets", a.datasets.join(",")), ("--algorithms", a.algorithms.join(",")), ("--seeds", a.seeds.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(","))] {
        if !v.is_empty() {
            cmd.args([flag, &v]);
        }
    }
    if a.json {
        cmd.arg("--json");
    }
    let status = cmd.status().with_context(|| format!("cannot start {}", python.display()))?;
    if !status.success() {
        bail!("the Ray driver {} failed ({status})", script.display());
    }
    Ok(())
}

/// Flags of `pbrl eval`.
#[derive(Args)]
struct EvalArgs {
    /// A run directory or policy.safetensors; or `expert` (the task's scripted expert) or
    /// `random` (uniform actions), to check the loop itself.
    #[arg(long)]
    policy: String,
    /// Environment: metaworld:TASK-v3 (success rate) or dmc:DOMAIN-TASK (return), e.g.
    /// metaworld:drawer-open-v3, dmc:walker-walk.
    #[arg(long)]
    env: String,
    /// Episodes.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed of the episodes' layouts and goals.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Torch threads.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(i32).range(1..))]
    threads: i32,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    json: bool,
}

fn eval(a: EvalArgs, _quiet: bool) -> Result<()> {
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    pbrl_learn::configure_cpu(a.threads, false)?;
    let task = a.env.split_once(':').map(|(_, t)| t.to_string()).unwrap_or_default();
    let loc = pbrl_sim::bridge::BridgeLocation::find()?;
    let mut rng = pbrl_pairs::rng::Rng::new(a.seed ^ 0x5EED);
    let loaded = match a.policy.as_str() {
        "expert" | "random" => None,
        path => Some(pbrl_learn::run::LoadedPolicy::load(path.as_ref()).with_context(|| format!("failed to load policy '{path}'"))?),
    };
    let report = pbrl_sim::collect::evaluate(&loc, &a.env, a.episodes, a.seed, &mut |bridge, obs| match (&loaded, a.policy.as_str()) {
        (Some(p), _) => {
            if obs.len() != p.obs_dim {
                return Err(pbrl_sim::Error::Invalid(format!("the policy takes {} observation values, {} gives {}", p.obs_dim, a.env, obs.len())));
            }
            p.act(obs).map_err(|e| pbrl_sim::Error::Invalid(e.to_string()))
        }
        (None, "expert") => bridge.expert_action(&task),
        _ => Ok((0..bridge.info.action_dim).map(|_| (2.0 * rng.unit() - 1.0) as f32).collect()),
    })
    .with_context(|| format!("failed to evaluate on {}", a.env))?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        if a.env.starts_with("dmc:") {
            outln!("{} on {}: mean return {:.2} over {} episodes", a.policy, a.env, report.mean_return, report.episodes);
        } else {
            outln!("{} on {}: success {:.3} over {} episodes, mean return {:.2}", a.policy, a.env, report.success_rate, report.episodes, report.mean_return);
        }
    }
    Ok(())
}

#[derive(Subcommand)]
enum Train {
    /// Reward-model ensemble by Bradley-Terry MLE on a preference set (paper Table 7).
    Reward(RewardArgs),
    /// PVO (paper §3.4): Q by the value alignment loss on unlabelled segment pairs, V by
    /// expectile regression, π by AWR; streaming replay capped by --memory, checkpoints, --resume.
    Pvo(PvoArgs),
    /// IQL, the paper's main baseline: the same networks, batches and hyperparameters as PVO
    /// with Q trained by the TD loss on r̂ instead of the value alignment loss.
    Iql(IqlArgs),
    /// XQL (Garg et al. 2023): V by Gumbel regression (temperature 1.0, clipped and
    /// max-normalised), Q by TD, π by AWR; --va: Q by the value alignment loss (paper §5.3).
    Xql(XqlArgs),
    /// TD3+BC (Fujimoto & Gu 2021): deterministic actor, twin critics with target policy
    /// smoothing (noise 0.2 clipped at 0.5), actor every 2 critic steps maximising
    /// λQ − (π(s) − a)² with λ = 2.5 / mean|Q|; --va: critics by the value alignment loss
    /// with the policy-type induced reward (paper §5.3).
    Td3bc(Td3BcArgs),
    /// APPO (Kang & Oh 2025), reconstructed (no reference code): twin LeakyReLU critics by
    /// λ·(Q(s, π) − Q(s, a)) + ℓ₁ alignment of the policy-type induced reward Q − γV on segment
    /// pairs (per step: the segment sums' difference / L), V towards min Q̄(s, π), a SAC actor
    /// with learned α (Table 7: π lr 3e-5, τ 0.001).
    Appo(AppoArgs),
    /// PAC, the paper's Algorithm 2: APPO with the squared value alignment loss (Eq. 6, per
    /// step as APPO's) in place of the ℓ₁ alignment.
    Pac(AppoArgs),
    /// Transition model for `pbrl train pvo --transition-model` (paper appendix F.1): an
    /// ensemble of Gaussian MLPs fitted by maximum likelihood (Eq. 3) on the store's
    /// transitions, a uniform sample of --max-transitions of them when the store is larger.
    Dynamics(DynamicsArgs),
}

/// Flags of `pbrl train appo` and `pbrl train pac`.
#[derive(Args)]
struct AppoArgs {
    #[command(flatten)]
    common: TrainArgs,
    /// Conservatism weight lambda of Q(s, pi(s)) − Q(s, a) against the per-step alignment
    /// (neither paper states the value used; 0.03 is an unofficial reimplementation's). The
    /// term has no lower bound: on Meta-World dial-turn λ = 1 diverged (Q's mean −1.2e3 at 5k
    /// steps, −1.4e4 at 12k), while 0.03 barely restrains the actor (docs/results/va-ablation.md).
    #[arg(long, default_value_t = 0.03)]
    lambda: f64,
    /// Adam learning rate of the actor (--lr is the critics', V's and alpha's).
    #[arg(long, default_value_t = 3e-5)]
    pi_lr: f64,
    /// Initial entropy temperature alpha (then learned towards entropy −dim(A)).
    #[arg(long, default_value_t = 0.2)]
    alpha_init: f64,
    /// Bounded critics LO,HI: each Q is LO + (HI − LO)·sigmoid(network output), so no Q can
    /// leave the range of the reward's values. For min-max-scaled r̂ ([0, 1], the default
    /// --reward-scale) that range is 0,1/(1 − γ), i.e. 0,100 at γ 0.99. Off by default (the
    /// papers' unbounded critics; on the medium-replay drawer-open buffer their mean Q fell
    /// to −76 … −20 527, docs/results/va-ablation.md).
    #[arg(long, value_name = "LO,HI", value_delimiter = ',')]
    q_bounds: Option<Vec<f64>>,
    #[command(flatten)]
    pairs: PairArgs,
}

fn train_appo(a: AppoArgs, quiet: bool, alignment: pbrl_learn::agents::appo::Alignment) -> Result<()> {
    a.pairs.check()?;
    if !(a.alpha_init > 0.0 && a.alpha_init.is_finite()) || !(a.lambda >= 0.0 && a.lambda.is_finite()) {
        bail!("--alpha-init must be positive and --lambda non-negative");
    }
    let q_bounds = match a.q_bounds.as_deref() {
        None => None,
        Some(&[lo, hi]) if lo.is_finite() && hi.is_finite() && lo < hi => Some((lo, hi)),
        Some(b) => bail!("--q-bounds must be two finite numbers LO,HI with LO < HI (got {b:?})"),
    };
    let c = &a.common;
    let cfg = pbrl_learn::agents::appo::AppoConfig {
        alignment,
        gamma: c.gamma,
        lambda: a.lambda,
        lr: c.lr,
        pi_lr: a.pi_lr,
        alpha_init: a.alpha_init,
        target_tau: 0.001,
        hidden: c.hidden.clone(),
        batch: c.batch,
        pairs: a.pairs.pairs,
        segment_len: a.pairs.segment_len,
        adam_eps: 1e-8,
        noise_seed: c.seed,
        q_bounds,
    };
    let name = match alignment {
        pbrl_learn::agents::appo::Alignment::L1 => "APPO",
        pbrl_learn::agents::appo::Alignment::Squared => "PAC",
    };
    train_agent(a.common, quiet, name, |od, ad, device| pbrl_learn::agents::appo::Appo::new(od, ad, cfg, device))
}

/// Flags of `pbrl train dynamics`.
#[derive(Args)]
struct DynamicsArgs {
    /// Trajectory store.
    #[arg(long)]
    store: PathBuf,
    /// Output weights (NAME.safetensors); NAME.json beside it holds the configuration and fit.
    #[arg(short, long)]
    output: PathBuf,
    /// Ensemble members.
    #[arg(long, default_value_t = 5)]
    ensemble: usize,
    /// Hidden layer widths.
    #[arg(long, value_delimiter = ',', default_values_t = vec![200i64, 200, 200, 200])]
    hidden: Vec<i64>,
    /// Passes over the training transitions (per member).
    #[arg(long, default_value_t = 20)]
    epochs: usize,
    /// Transitions per gradient step.
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Fraction of transitions held out to report the fit.
    #[arg(long, default_value_t = 0.1)]
    holdout: f64,
    /// Most transitions held in memory: a larger store is sampled uniformly down to this.
    #[arg(long, default_value_t = 1_000_000)]
    max_transitions: usize,
    /// β of the β-NLL loss (Seitzer et al. 2022): each step's likelihood weighed by its
    /// predicted variance^β; 0 is the plain Gaussian likelihood, whose fit of the mean
    /// stalled on Meta-World (dial-turn, one member, 4 epochs: held-out MSE 0.94× that of
    /// "no change"; 0.055× at 0.5 with the dimensions that never move left out).
    #[arg(long, default_value_t = 0.5)]
    nll_beta: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    compute: Compute,
    /// Overwrite OUTPUT if it exists.
    #[arg(long)]
    force: bool,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    json: bool,
}

fn train_dynamics(a: DynamicsArgs, quiet: bool) -> Result<()> {
    use pbrl_learn::dynamics::{load_transitions, DynamicsConfig, DynamicsEnsemble};
    if a.output.extension().and_then(|e| e.to_str()) != Some("safetensors") {
        bail!("{}: the output must end in .safetensors", a.output.display());
    }
    if (a.output.exists() || a.output.with_extension("json").exists()) && !a.force {
        bail!("{}: output exists (use --force to overwrite)", a.output.display());
    }
    if !(0.0..1.0).contains(&a.holdout) {
        bail!("--holdout must be in [0, 1), got {}", a.holdout);
    }
    if a.ensemble == 0 || a.epochs == 0 || a.batch == 0 || a.max_transitions == 0 || a.hidden.iter().any(|&h| h <= 0) {
        bail!("--ensemble, --epochs, --batch, --max-transitions and every --hidden width must be at least 1");
    }
    let device = a.compute.apply()?;
    let reader = StoreReader::open(&a.store).with_context(|| format!("failed to open store '{}'", a.store.display()))?;
    let cfg = DynamicsConfig { ensemble: a.ensemble, hidden: a.hidden.clone(), epochs: a.epochs, batch: a.batch, lr: a.lr, seed: a.seed, holdout: a.holdout, max_transitions: a.max_transitions, nll_beta: a.nll_beta };
    let t = std::time::Instant::now();
    let data = load_transitions(&reader, a.max_transitions, a.seed, device).with_context(|| format!("failed to read the transitions of '{}'", a.store.display()))?;
    let m = reader.manifest();
    let mut model = DynamicsEnsemble::new(m.obs_dim, m.action_dim, &cfg, device);
    let bar = ProgressBar::new((a.epochs * a.ensemble) as u64).with_style(
        ProgressStyle::with_template("{spinner} transition model [{bar:30}] {pos}/{len} epochs ({per_sec}, {eta}) {msg}").expect("template").progress_chars("=> "),
    );
    bar.set_draw_target(if quiet || a.json { ProgressDrawTarget::hidden() } else { ProgressDrawTarget::stderr_with_hz(5) });
    let report = model.fit(&data, &cfg, &mut |k, _, nll| {
        bar.set_message(format!("member {k} nll {nll:.3}"));
        bar.inc(1);
    }).with_context(|| format!("failed to fit a transition model on '{}'", a.store.display()))?;
    bar.finish_and_clear();
    model.save(&a.output, &cfg, &report, &reader).with_context(|| format!("failed to write '{}'", a.output.display()))?;
    let secs = t.elapsed().as_secs_f64();
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "output": a.output, "report": report, "seconds": secs, "peak_rss_bytes": peak_rss_bytes() }))?);
    } else {
        outln!(
            "wrote {}: {} members on {} of {} transitions; held-out step MSE {:.3e} (no-change baseline {:.3e}), {:.1} s",
            a.output.display(), a.ensemble, report.train_transitions, report.store_transitions, report.heldout_mse, report.heldout_mse_no_change, secs
        );
    }
    Ok(())
}

/// Where a training command computes: `--threads`, `--device`.
#[derive(Args)]
struct Compute {
    /// Torch threads (1 when another process shares the cores).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(i32).range(1..))]
    threads: i32,
    /// cpu, cuda or cuda:N (CUDA needs its libraries: `CUDA=1 bash tools/setup.sh`).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Treat denormal floats as zero on the CPU (x86-64 FTZ/DAZ, as PyTorch's
    /// `set_flush_denormal`), for long runs in which Adam's moments of dead units decay below
    /// 1e-38 and slow its square roots. It may change a run's low bits, so it is recorded and
    /// a resume must match it.
    #[arg(long)]
    flush_denormals: bool,
}

impl Compute {
    /// Sets libtorch's thread count (and the allocator, see `pbrl_learn::configure_cpu`)
    /// and parses the device.
    fn apply(&self) -> Result<tch::Device> {
        pbrl_learn::configure_cpu(self.threads, self.flush_denormals)?;
        Ok(pbrl_learn::parse_device(&self.device)?)
    }
}

/// Flags every `pbrl train` agent shares: data, run, evaluation, the networks' shape and
/// learning rate.
#[derive(Args)]
struct TrainArgs {
    /// Trajectory store: a Parquet directory or an MCAP file, local or in a bucket
    /// (s3://BUCKET/PATH, configured by AWS_* from the environment; streamed by range).
    #[arg(long)]
    store: PathBuf,
    /// Reward model from `pbrl train reward` (NAME.safetensors with NAME.json beside it).
    #[arg(long, required_unless_present = "true_reward")]
    reward: Option<PathBuf>,
    /// Learn from the store's own reward column instead of a reward model: the ground truth
    /// that preference labels stand in for, so the run is the preference-based runs' upper
    /// bound (scaled by --reward-scale like r̂).
    #[arg(long, conflicts_with = "reward")]
    true_reward: bool,
    /// Run directory (config.json, metrics.jsonl, policy.safetensors, policy.json).
    #[arg(short, long)]
    output: PathBuf,
    /// Gradient steps (the paper: 250000).
    #[arg(long, default_value_t = 250_000)]
    steps: usize,
    /// Transitions per batch.
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// Discount gamma.
    #[arg(long, default_value_t = 0.99)]
    gamma: f64,
    /// Adam learning rate of every network.
    #[arg(long, default_value_t = 3e-4)]
    lr: f64,
    /// Hidden widths of every network.
    #[arg(long, value_delimiter = ',', default_values_t = vec![256i64, 256, 256])]
    hidden: Vec<i64>,
    /// How r̂ is scaled before training: min-max to [0, 1] over the dataset, as it is, or
    /// standardised over the dataset.
    #[arg(long, value_enum, default_value_t = RewardScaleArg::MinMax)]
    reward_scale: RewardScaleArg,
    /// A metrics line every this many steps.
    #[arg(long, default_value_t = 1000)]
    log_every: usize,
    /// Resident replay budget: 64MiB, 512MiB, 2GiB. Stores larger than this are streamed.
    #[arg(long, default_value = "1GiB")]
    memory: String,
    /// When streaming, swap one resident episode every this many steps.
    #[arg(long, default_value_t = 1)]
    refresh_every: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    compute: Compute,
    /// An atomic checkpoint (networks, targets, Adam state, RNG, replay) every this many steps.
    #[arg(long, default_value_t = 10_000)]
    checkpoint_every: usize,
    /// Evaluate in this simulator environment during training (e.g. metaworld:drawer-open-v3).
    #[arg(long)]
    eval: Option<String>,
    /// Evaluate every this many steps (with --eval).
    #[arg(long, default_value_t = 10_000)]
    eval_every: usize,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 10)]
    eval_episodes: usize,
    /// Continue a run from OUTPUT's last checkpoint (same flags as the run).
    #[arg(long)]
    resume: bool,
    /// Replace OUTPUT if it exists.
    #[arg(long, conflicts_with = "resume")]
    force: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// The AWR policy's and the expectile V's flags (IQL, PVO).
#[derive(Args)]
struct ExpectileAwrArgs {
    /// AWR inverse temperature beta (Eq. 7). Default: 10 for IQL (Table 7), 3 for PVO: at 10
    /// PVO's wider advantages put ~9 % of the AWR weights at the cap and its policy swings and
    /// collapses while Q and V are the same (docs/results/pvo-stability.md, stage 3).
    #[arg(long)]
    beta: Option<f64>,
    /// Expectile tau of the V regression (Eq. 5).
    #[arg(long, default_value_t = 0.7)]
    expectile: f64,
    #[command(flatten)]
    schedule: ActorLrScheduleArgs,
}

/// The AWR policy's learning-rate schedule (IQL, PVO, XQL).
#[derive(Args)]
struct ActorLrScheduleArgs {
    /// The policy's learning rate over the run: annealed to 0 by a cosine over --steps, as
    /// the IQL implementation the paper built on does (LiRE's, from CORL: CosineAnnealingLR on
    /// the actor; XQL's code, from IQL's, too), or constant (Table 7 names only the rate).
    /// Cosine is the default: on 11 paired PVO cells of the medium-expert grid it was >= the
    /// constant rate on 9 (mean final success 89.1 vs 87.3 %), keeping the policy out of late
    /// dips; on slow dial-turn it cost PVO 16 points (docs/results/pvo-stability.md, stage 4).
    #[arg(long, value_enum, default_value_t = ActorLrSchedule::Cosine)]
    actor_lr_schedule: ActorLrSchedule,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ActorLrSchedule {
    Constant,
    Cosine,
}

impl ExpectileAwrArgs {
    /// The AWR temperature: --beta, else the agent's default.
    fn beta_or(&self, default: f64) -> f64 {
        self.beta.unwrap_or(default)
    }
}

impl ActorLrScheduleArgs {
    /// The agents' `actor_lr_cosine_steps` for a run of `steps`.
    fn actor_lr_cosine_steps(&self, steps: usize) -> Option<u64> {
        (self.actor_lr_schedule == ActorLrSchedule::Cosine).then_some(steps as u64)
    }
}

/// The unlabelled segment pairs of the value alignment loss (PVO, and `--va`).
#[derive(Args)]
struct PairArgs {
    /// Unlabelled segment pairs per batch.
    #[arg(long, default_value_t = 16)]
    pairs: usize,
    /// Steps per segment of the value alignment loss's unlabelled pairs (the preference
    /// labels keep the length they were sampled with, see `pbrl-data pairs --segment-len`).
    /// The paper uses its preference length, 25; shorter segments pin Q's step-to-step
    /// variation better (docs/results/pvo-stability.md).
    #[arg(long, default_value_t = 25)]
    segment_len: u32,
}

impl PairArgs {
    fn check(&self) -> Result<()> {
        if self.pairs == 0 || self.segment_len == 0 {
            bail!("--pairs and --segment-len must be at least 1");
        }
        Ok(())
    }
}

/// Flags of `pbrl train pvo`.
#[derive(Args)]
struct PvoArgs {
    #[command(flatten)]
    common: TrainArgs,
    #[command(flatten)]
    awr: ExpectileAwrArgs,
    #[command(flatten)]
    va: PairArgs,
    /// Which V gives V(s_{l+1}) in the value alignment loss: the one updated this step, the
    /// one before its update, or a Polyak-averaged target V.
    #[arg(long, value_enum, default_value_t = NextVArg::Updated)]
    next_v: NextVArg,
    /// Compare the batch's segments as independent pairs, or every pair among the 2·pairs
    /// segments (the same expected loss, lower variance, same network cost).
    #[arg(long, value_enum, default_value_t = PairingArg::Independent)]
    pairing: PairingArg,
    /// A transition model from `pbrl train dynamics` (fitted on the same store): V(s_{l+1})
    /// becomes the mean of V over next states drawn from it (paper appendix F.1).
    #[arg(long)]
    transition_model: Option<PathBuf>,
    /// Next states drawn per segment step with --transition-model.
    #[arg(long, default_value_t = 5, requires = "transition_model")]
    model_samples: usize,
}

/// Flags of `pbrl train iql`.
#[derive(Args)]
struct IqlArgs {
    #[command(flatten)]
    common: TrainArgs,
    #[command(flatten)]
    awr: ExpectileAwrArgs,
}

/// Flags of `pbrl train xql`.
#[derive(Args)]
struct XqlArgs {
    #[command(flatten)]
    common: TrainArgs,
    /// Temperature beta of the Gumbel regression of V (Garg et al. 2023, Eq. 11; Table 7: 1.0).
    #[arg(long, default_value_t = 1.0)]
    temperature: f64,
    /// Clip of (Q − V)/temperature before the exponential (their code's max_clip).
    #[arg(long, default_value_t = 7.0)]
    max_clip: f64,
    /// AWR inverse temperature beta of the policy (Eq. 7; Table 7's value).
    #[arg(long, default_value_t = 10.0)]
    beta: f64,
    #[command(flatten)]
    schedule: ActorLrScheduleArgs,
    /// Train Q by the value alignment loss (Eq. 6) on unlabelled segment pairs instead of TD
    /// (XQL+VA, paper §5.3).
    #[arg(long)]
    va: bool,
    #[command(flatten)]
    pairs: PairArgs,
}

/// Flags of `pbrl train td3bc`.
#[derive(Args)]
struct Td3BcArgs {
    #[command(flatten)]
    common: TrainArgs,
    /// BC weight alpha: the actor maximises (alpha / mean|Q|) Q(s, pi(s)) − (pi(s) − a)².
    #[arg(long, default_value_t = 2.5)]
    alpha: f64,
    /// Standard deviation of the target policy smoothing noise.
    #[arg(long, default_value_t = 0.2)]
    policy_noise: f64,
    /// Clip of the smoothing noise.
    #[arg(long, default_value_t = 0.5)]
    noise_clip: f64,
    /// One actor and target update every this many critic updates.
    #[arg(long, default_value_t = 2)]
    policy_freq: u32,
    /// Train the critics by the value alignment loss (Eq. 6) on unlabelled segment pairs with
    /// the policy-type induced reward Q(s, a) − γ Q_target(s′, π(s′)) instead of TD
    /// (TD3+BC+VA, paper §5.3).
    #[arg(long)]
    va: bool,
    #[command(flatten)]
    pairs: PairArgs,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum NextVArg {
    Updated,
    Before,
    Target,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum PairingArg {
    Independent,
    All,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum RewardScaleArg {
    MinMax,
    Raw,
    Standard,
}

fn train_pvo(a: PvoArgs, quiet: bool) -> Result<()> {
    a.va.check()?;
    let c = &a.common;
    let cfg = pbrl_learn::agents::pvo::PvoConfig {
        gamma: c.gamma,
        expectile: a.awr.expectile,
        beta: a.awr.beta_or(pbrl_learn::agents::pvo::PvoConfig::default().beta),
        lr: c.lr,
        target_tau: 0.005,
        hidden: c.hidden.clone(),
        batch: c.batch,
        pairs: a.va.pairs,
        segment_len: a.va.segment_len,
        adam_eps: 1e-8,
        next_v: match a.next_v {
            NextVArg::Updated => pbrl_learn::agents::pvo::NextV::Updated,
            NextVArg::Before => pbrl_learn::agents::pvo::NextV::Before,
            NextVArg::Target => pbrl_learn::agents::pvo::NextV::Target,
        },
        pairing: match a.pairing {
            PairingArg::Independent => pbrl_learn::agents::pvo::Pairing::Independent,
            PairingArg::All => pbrl_learn::agents::pvo::Pairing::All,
        },
        actor_lr_cosine_steps: a.awr.schedule.actor_lr_cosine_steps(c.steps),
        transition_model: a.transition_model.as_ref().map(|p| pbrl_learn::agents::pvo::TransitionModelUse { path: p.display().to_string(), samples: a.model_samples, seed: c.seed }),
    };
    let model = match &a.transition_model {
        None => None,
        Some(path) => {
            if a.model_samples == 0 {
                bail!("--model-samples must be at least 1");
            }
            let device = a.common.compute.apply()?;
            let (model, sha) = pbrl_learn::dynamics::DynamicsEnsemble::load(path, device).with_context(|| format!("failed to load transition model '{}'", path.display()))?;
            let reader = StoreReader::open(&c.store).with_context(|| format!("failed to open store '{}'", c.store.display()))?;
            if sha != pbrl_pairs::prefs::manifest_sha256(reader.manifest()) {
                bail!("{}: the transition model was fitted on another store than '{}' (its manifest differs)", path.display(), c.store.display());
            }
            Some(model)
        }
    };
    train_agent(a.common, quiet, "PVO", |od, ad, device| {
        let pvo = pbrl_learn::agents::pvo::Pvo::new(od, ad, cfg, device)?;
        Ok(match model {
            Some(m) => pvo.with_transition_model(m),
            None => pvo,
        })
    })
}

fn train_iql(a: IqlArgs, quiet: bool) -> Result<()> {
    let c = &a.common;
    let cfg = pbrl_learn::agents::iql::IqlConfig { gamma: c.gamma, expectile: a.awr.expectile, beta: a.awr.beta_or(pbrl_learn::agents::iql::IqlConfig::default().beta), lr: c.lr, target_tau: 0.005, hidden: c.hidden.clone(), batch: c.batch, adam_eps: 1e-8, actor_lr_cosine_steps: a.awr.schedule.actor_lr_cosine_steps(c.steps) };
    train_agent(a.common, quiet, "IQL", |od, ad, device| pbrl_learn::agents::iql::Iql::new(od, ad, cfg, device))
}

fn train_xql(a: XqlArgs, quiet: bool) -> Result<()> {
    a.pairs.check()?;
    if !(a.temperature > 0.0 && a.temperature.is_finite()) {
        bail!("--temperature must be a positive number");
    }
    let c = &a.common;
    let cfg = pbrl_learn::agents::xql::XqlConfig {
        gamma: c.gamma,
        temperature: a.temperature,
        max_clip: a.max_clip,
        beta: a.beta,
        lr: c.lr,
        target_tau: 0.005,
        hidden: c.hidden.clone(),
        batch: c.batch,
        adam_eps: 1e-8,
        va: a.va,
        pairs: if a.va { a.pairs.pairs } else { 0 },
        segment_len: if a.va { a.pairs.segment_len } else { 1 },
        actor_lr_cosine_steps: a.schedule.actor_lr_cosine_steps(c.steps),
    };
    let name = if a.va { "XQL+VA" } else { "XQL" };
    train_agent(a.common, quiet, name, |od, ad, device| pbrl_learn::agents::xql::Xql::new(od, ad, cfg, device))
}

fn train_td3bc(a: Td3BcArgs, quiet: bool) -> Result<()> {
    a.pairs.check()?;
    if a.policy_freq == 0 {
        bail!("--policy-freq must be at least 1");
    }
    let c = &a.common;
    let cfg = pbrl_learn::agents::td3bc::Td3BcConfig {
        gamma: c.gamma,
        alpha: a.alpha,
        policy_noise: a.policy_noise,
        noise_clip: a.noise_clip,
        policy_freq: a.policy_freq,
        lr: c.lr,
        target_tau: 0.005,
        hidden: c.hidden.clone(),
        batch: c.batch,
        adam_eps: 1e-8,
        va: a.va,
        pairs: if a.va { a.pairs.pairs } else { 0 },
        segment_len: if a.va { a.pairs.segment_len } else { 1 },
        noise_seed: c.seed,
    };
    let name = if a.va { "TD3+BC+VA" } else { "TD3+BC" };
    train_agent(a.common, quiet, name, |od, ad, device| pbrl_learn::agents::td3bc::Td3Bc::new(od, ad, cfg, device))
}

/// Everything `pbrl train AGENT` does around the agent: checks, the run loop, the summary.
fn train_agent<A: pbrl_learn::agent::Agent>(a: TrainArgs, quiet: bool, name: &str, make: impl FnOnce(usize, usize, tch::Device) -> tch::Result<A>) -> Result<()> {
    if a.resume && !a.output.join("config.json").exists() {
        bail!("{}: nothing to resume (no run there)", a.output.display());
    }
    if a.output.exists() && !a.force && !a.resume {
        bail!("{}: output exists (use --resume to continue it, --force to replace it)", a.output.display());
    }
    if a.steps == 0 || a.batch == 0 {
        bail!("--steps and --batch must be at least 1");
    }
    let device = a.compute.apply()?;
    let reader = StoreReader::open(&a.store).with_context(|| format!("failed to open store '{}'", a.store.display()))?;
    let model = match &a.reward {
        Some(p) => Some(RewardEnsemble::load(p, device).with_context(|| format!("failed to load reward model '{}'", p.display()))?),
        None => None,
    };
    let reward = model.as_ref().map_or(pbrl_learn::run::RewardSource::Store, pbrl_learn::run::RewardSource::Model);
    let memory_bytes = pbrl_learn::run::parse_size(&a.memory).context("--memory")?;
    let reward_scale = match a.reward_scale {
        RewardScaleArg::MinMax => pbrl_learn::run::RewardScale::MinMax,
        RewardScaleArg::Raw => pbrl_learn::run::RewardScale::Raw,
        RewardScaleArg::Standard => pbrl_learn::run::RewardScale::Standard,
    };
    let opts = pbrl_learn::run::RunOptions { steps: a.steps, seed: a.seed, log_every: a.log_every, memory_bytes, refresh_every: a.refresh_every, checkpoint_every: a.checkpoint_every, resume: a.resume, reward_model: a.reward.as_ref().map_or_else(|| pbrl_learn::run::TRUE_REWARD_LABEL.to_string(), |p| p.display().to_string()), eval_every: if a.eval.is_some() { a.eval_every } else { 0 }, reward_scale, flush_denormals: a.compute.flush_denormals };
    let loc = match &a.eval {
        Some(_) => Some(pbrl_sim::bridge::BridgeLocation::find()?),
        None => None,
    };
    let (eval_env, eval_episodes, eval_seed) = (a.eval.clone().unwrap_or_default(), a.eval_episodes.max(1), a.seed);
    let mut evaluate = |act: pbrl_learn::run::ActFn<'_>| -> pbrl_learn::run::EvalResult {
        let loc = loc.as_ref().expect("only called with --eval");
        let r = pbrl_sim::collect::evaluate(loc, &eval_env, eval_episodes, eval_seed, &mut |_, obs| act(obs).map_err(|e| pbrl_sim::Error::Invalid(e.to_string())))
            .map_err(|e| pbrl_learn::Error::Invalid(format!("evaluation on {eval_env}: {e}")))?;
        Ok((r.success_rate, r.mean_return))
    };
    if a.force && a.output.exists() {
        std::fs::remove_dir_all(&a.output).with_context(|| format!("failed to replace '{}'", a.output.display()))?;
    }
    // The run directory is written in place: its checkpoints are what --resume continues.
    let bar = ProgressBar::new(a.steps as u64).with_style(
        ProgressStyle::with_template(&format!("{{spinner}} {} [{{bar:30}}] {{pos}}/{{len}} steps ({{per_sec}}, {{eta}}) {{msg}}", name.to_lowercase())).expect("template").progress_chars("=> "),
    );
    bar.set_draw_target(if quiet || a.json { ProgressDrawTarget::hidden() } else { ProgressDrawTarget::stderr_with_hz(5) });
    let r = pbrl_learn::run::train(&a.store, &reader, reward, |od, ad| make(od, ad, device), &opts, &a.output, device, &mut |step, m| {
        if step % 50 == 0 {
            bar.set_message(A::progress(m));
        }
        bar.inc(1);
    }, &mut evaluate);
    bar.finish_and_clear();
    let summary = match r {
        Ok(s) => s,
        Err(e) => {
            // A run that failed before its first checkpoint leaves nothing behind.
            if !a.resume && !a.output.join("checkpoint.json").exists() {
                let _ = std::fs::remove_dir_all(&a.output);
            }
            return Err(e).with_context(|| format!("failed to train {name} on '{}'", a.store.display()));
        }
    };
    if a.json {
        let mut v = serde_json::to_value(&summary)?;
        v["peak_rss_bytes"] = peak_rss_bytes().into();
        outln!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        outln!("wrote {}: {} {name} steps at {:.1} steps/s", a.output.display(), summary.steps, summary.steps_per_second);
    }
    Ok(())
}

/// Flags of `pbrl train reward`.
#[derive(Args)]
struct RewardArgs {
    /// Trajectory store the preference set was sampled from (local or s3://…, as for
    /// `train pvo --store`).
    #[arg(long)]
    store: PathBuf,
    /// Preference set (from `pbrl-data pairs`).
    #[arg(long)]
    prefs: PathBuf,
    /// Output weights (NAME.safetensors); NAME.json beside it holds the configuration.
    #[arg(short, long)]
    output: PathBuf,
    /// Passes over the training pairs.
    #[arg(long, default_value_t = 300)]
    epochs: usize,
    /// Ensemble members.
    #[arg(long, default_value_t = 3)]
    ensemble: usize,
    /// Pairs per gradient step.
    #[arg(long, default_value_t = 512)]
    batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Hidden layer widths.
    #[arg(long, value_delimiter = ',', default_values_t = vec![128i64, 128, 128])]
    hidden: Vec<i64>,
    /// Fraction of pairs held out for the accuracy report.
    #[arg(long, default_value_t = 0.1)]
    holdout: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    compute: Compute,
    /// Overwrite OUTPUT if it exists.
    #[arg(long)]
    force: bool,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    json: bool,
}

fn train_reward(a: RewardArgs, quiet: bool) -> Result<()> {
    if a.output.extension().and_then(|e| e.to_str()) != Some("safetensors") {
        bail!("{}: the output must end in .safetensors", a.output.display());
    }
    let json_path = a.output.with_extension("json");
    if (a.output.exists() || json_path.exists()) && !a.force {
        bail!("{}: output exists (use --force to overwrite)", a.output.display());
    }
    if !(0.0..1.0).contains(&a.holdout) {
        bail!("--holdout must be in [0, 1), got {}", a.holdout);
    }
    if a.ensemble == 0 || a.hidden.iter().any(|&h| h <= 0) {
        bail!("--ensemble and every --hidden width must be at least 1");
    }
    let device = a.compute.apply()?;
    let reader = StoreReader::open(&a.store).with_context(|| format!("failed to open store '{}'", a.store.display()))?;
    let (meta, rows) = reward::load_prefs(&reader, &a.prefs).with_context(|| format!("failed to read preference set '{}'", a.prefs.display()))?;
    let m = reader.manifest();
    let cfg = RewardConfig { ensemble: a.ensemble, hidden: a.hidden.clone(), epochs: a.epochs, batch: a.batch, lr: a.lr, seed: a.seed, holdout: a.holdout };
    let ens = RewardEnsemble::new(m.obs_dim, m.action_dim, m.obs_mean.clone(), m.obs_std.clone(), &cfg, device);
    let pairs = ens.pair_tensors(&reader, &rows).with_context(|| format!("failed to read the segments of '{}' from '{}'", a.prefs.display(), a.store.display()))?;
    let bar = ProgressBar::new((a.epochs * a.ensemble) as u64).with_style(
        ProgressStyle::with_template("{spinner} reward model [{bar:30}] {pos}/{len} epochs ({per_sec}, {eta}) {msg}").expect("template").progress_chars("=> "),
    );
    bar.set_draw_target(if quiet || a.json { ProgressDrawTarget::hidden() } else { ProgressDrawTarget::stderr_with_hz(5) });
    let t = std::time::Instant::now();
    let report = reward::train(&ens, &pairs, &cfg, &mut |k, _, loss| {
        bar.set_message(format!("member {k} loss {loss:.4}"));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    // Write both files under temporary names, then rename: never a half-written model.
    let tmp_w = a.output.with_extension("safetensors.tmp");
    let tmp_j = json_path.with_extension("json.tmp");
    let file = RewardModelFile {
        format: "pbrl-reward-model".into(),
        input: "concat((obs - obs_mean) / (obs_std + obs_std_eps), action)".into(),
        hidden: cfg.hidden.clone(),
        ensemble: cfg.ensemble,
        obs_dim: m.obs_dim,
        action_dim: m.action_dim,
        obs_mean: m.obs_mean.clone(),
        obs_std: m.obs_std.clone(),
        obs_std_eps: reward::OBS_STD_EPS,
        config: cfg,
        report: report.clone(),
        prefs: meta,
    };
    let result = (|| -> Result<()> {
        ens.save_weights(&tmp_w)?;
        std::fs::write(&tmp_j, serde_json::to_string_pretty(&file)?)?;
        std::fs::rename(&tmp_w, &a.output)?;
        std::fs::rename(&tmp_j, &json_path)?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp_w);
        let _ = std::fs::remove_file(&tmp_j);
        return Err(e).with_context(|| format!("failed to write '{}'", a.output.display()));
    }
    let secs = t.elapsed().as_secs_f64();
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "output": a.output, "report": report, "seconds": secs }))?);
    } else {
        let pct = |v: Option<f64>| v.map(|x| format!("{:.1}%", 100.0 * x)).unwrap_or_else(|| "n/a".into());
        outln!(
            "wrote {}: {} members, accuracy train {} ({} pairs), held-out {} ({} pairs), {:.1} s",
            a.output.display(),
            file.ensemble,
            pct(report.train_accuracy),
            report.train_pairs,
            pct(report.heldout_accuracy),
            report.heldout_pairs,
            secs
        );
    }
    Ok(())
}

/// Peak resident set size of this process (VmHWM), where the OS reports it.
fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: u64 = status.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

fn main() -> ExitCode {
    // first, before any tensor exists (and inherited by the runner's children)
    pbrl_learn::pin_cpu_numerics();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let r = match cli.command {
        Command::Train(Train::Reward(a)) => train_reward(a, cli.quiet),
        Command::Train(Train::Pvo(a)) => train_pvo(a, cli.quiet),
        Command::Eval(a) => eval(a, cli.quiet),
        Command::Experiment(a) => experiment(a, cli.quiet),
        Command::Report(a) => report(a),
        Command::Collect(a) => collect_sac::run(a, cli.quiet),
        Command::Train(Train::Iql(a)) => train_iql(a, cli.quiet),
        Command::Train(Train::Xql(a)) => train_xql(a, cli.quiet),
        Command::Train(Train::Td3bc(a)) => train_td3bc(a, cli.quiet),
        Command::Train(Train::Dynamics(a)) => train_dynamics(a, cli.quiet),
        Command::Train(Train::Appo(a)) => train_appo(a, cli.quiet, pbrl_learn::agents::appo::Alignment::L1),
        Command::Train(Train::Pac(a)) => train_appo(a, cli.quiet, pbrl_learn::agents::appo::Alignment::Squared),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pbrl: error: {}", pbrl_store::one_line(e.chain()));
            ExitCode::from(1)
        }
    }
}

