//! `pbrl train AGENT`: one module per command, each holding its flags and their conversion
//! into the agent's configuration (the agents themselves are `pbrl-learn/src/agents/`). What
//! every agent shares lives here: [`TrainArgs`] (data, run, evaluation, networks), [`Compute`],
//! the AWR and value-alignment flag groups, and [`train_agent`], the loop around any agent.
//!
//! Adding an agent: its file in `pbrl-learn/src/agents/`, its flags in a file here, and one
//! line in [`Train`] and in [`run`].
mod appo;
mod dppo;
mod dynamics;
mod ipl;
mod iql;
mod pvo;
mod reward;
mod td3bc;
mod xql;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use pbrl_learn::reward::RewardModel;
use pbrl_store::StoreReader;
use std::path::PathBuf;

#[derive(Subcommand)]
pub(crate) enum Train {
    /// A reward model by Bradley-Terry MLE on a preference set: the MLP ensemble (paper
    /// Table 7), the Preference Transformer (--model transformer) or DPPO's predictor
    /// (--model dppo).
    Reward(reward::RewardArgs),
    /// PVO (paper §3.4): Q by the value alignment loss on unlabelled segment pairs, V by
    /// expectile regression, π by AWR; streaming replay capped by --memory, checkpoints, --resume.
    Pvo(pvo::PvoArgs),
    /// IQL, the paper's main baseline: the same networks, batches and hyperparameters as PVO
    /// with Q trained by the TD loss on r̂ instead of the value alignment loss.
    Iql(iql::IqlArgs),
    /// IPL (Hejna & Sadigh 2023), no reward model: each Q_i learns from the labels through
    /// its implicit reward r = Q_i(s, a) − γ V(s′), by the logistic preference loss on the
    /// segments' sums of r plus λ·mean r² (λ = 3); V by expectile regression (τ = 0.75), π
    /// by AWR (β = 3), on the labelled segments only, as the authors' Meta-World config.
    Ipl(ipl::IplArgs),
    /// XQL (Garg et al. 2023): V by Gumbel regression (temperature 1.0, clipped and
    /// max-normalised), Q by TD, π by AWR; --va: Q by the value alignment loss (paper §5.3).
    Xql(xql::XqlArgs),
    /// TD3+BC (Fujimoto & Gu 2021): deterministic actor, twin critics with target policy
    /// smoothing (noise 0.2 clipped at 0.5), actor every 2 critic steps maximising
    /// λQ − (π(s) − a)² with λ = 2.5 / mean|Q|; --va: critics by the value alignment loss
    /// with the policy-type induced reward (paper §5.3).
    Td3bc(td3bc::Td3BcArgs),
    /// APPO (Kang & Oh 2025), reconstructed (no reference code): twin LeakyReLU critics by
    /// λ·(Q(s, π) − Q(s, a)) + ℓ₁ alignment of the policy-type induced reward Q − γV on segment
    /// pairs (per step: the segment sums' difference / L), V towards min Q̄(s, π), a SAC actor
    /// with learned α (Table 7: π lr 3e-5, τ 0.001).
    Appo(appo::AppoArgs),
    /// DPPO (An et al. 2023), no critic: a preference predictor (`train reward --model dppo`)
    /// scores dataset windows, and π is ranked against them: −mean log σ(λ·D_worse − D_better)/τ
    /// over pairs of windows, D the mean action distance to π (λ 1, τ 0.1).
    Dppo(dppo::DppoArgs),
    /// PAC, the paper's Algorithm 2: APPO with the squared value alignment loss (Eq. 6, per
    /// step as APPO's) in place of the ℓ₁ alignment.
    Pac(appo::AppoArgs),
    /// Transition model for `pbrl train pvo --transition-model` (paper appendix F.1): an
    /// ensemble of Gaussian MLPs fitted by maximum likelihood (Eq. 3) on the store's
    /// transitions, a uniform sample of --max-transitions of them when the store is larger.
    Dynamics(dynamics::DynamicsArgs),
}

/// Where a training command computes: `--threads`, `--device`.
#[derive(Args)]
pub(crate) struct Compute {
    /// Torch threads (1 when another process shares the cores).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(i32).range(1..))]
    pub(crate) threads: i32,
    /// cpu, cuda or cuda:N (CUDA needs its libraries: `CUDA=1 bash tools/setup.sh`).
    #[arg(long, default_value = "cpu")]
    pub(crate) device: String,
    /// Treat denormal floats as zero on the CPU (x86-64 FTZ/DAZ, as PyTorch's
    /// `set_flush_denormal`), for long runs in which Adam's moments of dead units decay below
    /// 1e-38 and slow its square roots. It may change a run's low bits, so it is recorded and
    /// a resume must match it.
    #[arg(long)]
    pub(crate) flush_denormals: bool,
}

impl Compute {
    /// Sets libtorch's thread count (and the allocator, see `pbrl_learn::configure_cpu`)
    /// and parses the device.
    fn apply(&self) -> Result<tch::Device> {
        pbrl_learn::configure_cpu(self.threads, self.flush_denormals)?;
        Ok(pbrl_learn::parse_device(&self.device)?)
    }
}

/// Where an agent that learns from a per-step reward takes it from: `--reward` or
/// `--true-reward` (exactly one).
#[derive(Args)]
pub(crate) struct RewardFlags {
    /// Reward model from `pbrl train reward` (NAME.safetensors with NAME.json beside it). Its
    /// raw r̂ over the store is computed once and kept beside it as NAME.STORE.rhat (4 bytes a
    /// transition), which later runs and relabels of the same model and store read.
    #[arg(long, required_unless_present = "true_reward")]
    pub(crate) reward: Option<PathBuf>,
    /// Learn from the store's own reward column instead of a reward model: the ground truth
    /// that preference labels stand in for, so the run is the preference-based runs' upper
    /// bound (scaled by --reward-scale like r̂).
    #[arg(long, conflicts_with = "reward")]
    pub(crate) true_reward: bool,
}

/// What a run learns from.
pub(crate) enum Learn {
    /// r̂ of a reward model.
    Model(PathBuf),
    /// The store's reward column.
    TrueReward,
    /// The labels of a preference set themselves (IPL).
    Labels(PathBuf),
}

impl From<RewardFlags> for Learn {
    fn from(r: RewardFlags) -> Learn {
        match r.reward {
            Some(p) => Learn::Model(p),
            None => Learn::TrueReward,
        }
    }
}

/// Flags every `pbrl train` agent shares: data, run, evaluation, the networks' shape and
/// learning rate.
#[derive(Args)]
pub(crate) struct TrainArgs {
    /// Trajectory store: a Parquet directory or an MCAP file, local or in a bucket
    /// (s3://BUCKET/PATH, configured by AWS_* from the environment; streamed by range).
    #[arg(long)]
    pub(crate) store: PathBuf,
    /// Run directory (config.json, metrics.jsonl, policy.safetensors, policy.json).
    #[arg(short, long)]
    pub(crate) output: PathBuf,
    /// Gradient steps (the paper: 250000).
    #[arg(long, default_value_t = 250_000)]
    pub(crate) steps: usize,
    /// Transitions per batch.
    #[arg(long, default_value_t = 256)]
    pub(crate) batch: usize,
    /// Discount gamma.
    #[arg(long, default_value_t = 0.99)]
    pub(crate) gamma: f64,
    /// Adam learning rate of every network.
    #[arg(long, default_value_t = 3e-4)]
    pub(crate) lr: f64,
    /// Hidden widths of every network.
    #[arg(long, value_delimiter = ',', default_values_t = vec![256i64, 256, 256])]
    pub(crate) hidden: Vec<i64>,
    /// How r̂ is scaled before training: min-max to [0, 1] over the dataset, as it is, or
    /// standardised over the dataset.
    #[arg(long, value_enum, default_value_t = RewardScaleArg::MinMax)]
    pub(crate) reward_scale: RewardScaleArg,
    /// A metrics line every this many steps.
    #[arg(long, default_value_t = 1000)]
    pub(crate) log_every: usize,
    /// Resident replay budget: 64MiB, 512MiB, 2GiB. Stores larger than this are streamed.
    #[arg(long, default_value = "1GiB")]
    pub(crate) memory: String,
    /// When streaming, swap one resident episode every this many steps.
    #[arg(long, default_value_t = 1)]
    pub(crate) refresh_every: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    #[command(flatten)]
    pub(crate) compute: Compute,
    /// An atomic checkpoint (networks, targets, Adam state, RNG, replay) every this many steps.
    #[arg(long, default_value_t = 10_000)]
    pub(crate) checkpoint_every: usize,
    /// Evaluate in this simulator environment during training (e.g. metaworld:drawer-open-v3).
    #[arg(long)]
    pub(crate) eval: Option<String>,
    /// Evaluate every this many steps (with --eval).
    #[arg(long, default_value_t = 10_000)]
    pub(crate) eval_every: usize,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 10)]
    pub(crate) eval_episodes: usize,
    /// Continue a run from OUTPUT's last checkpoint (same flags as the run).
    #[arg(long)]
    pub(crate) resume: bool,
    /// Replace OUTPUT if it exists.
    #[arg(long, conflicts_with = "resume")]
    pub(crate) force: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub(crate) enum RewardScaleArg {
    MinMax,
    Raw,
    Standard,
}

impl From<RewardScaleArg> for pbrl_learn::run::RewardScale {
    fn from(a: RewardScaleArg) -> Self {
        match a {
            RewardScaleArg::MinMax => pbrl_learn::run::RewardScale::MinMax,
            RewardScaleArg::Raw => pbrl_learn::run::RewardScale::Raw,
            RewardScaleArg::Standard => pbrl_learn::run::RewardScale::Standard,
        }
    }
}

/// The AWR policy's and the expectile V's flags (IQL, PVO).
#[derive(Args)]
pub(crate) struct ExpectileAwrArgs {
    /// AWR inverse temperature beta (Eq. 7). Default: 10 for IQL (Table 7), 3 for PVO: at 10
    /// PVO's wider advantages put ~9 % of the AWR weights at the cap and its policy swings and
    /// collapses while Q and V are the same (docs/results/pvo-stability.md, stage 3).
    #[arg(long)]
    pub(crate) beta: Option<f64>,
    /// Expectile tau of the V regression (Eq. 5).
    #[arg(long, default_value_t = 0.7)]
    pub(crate) expectile: f64,
    #[command(flatten)]
    pub(crate) schedule: ActorLrScheduleArgs,
}

/// The AWR policy's learning-rate schedule (IQL, PVO, XQL).
#[derive(Args)]
pub(crate) struct ActorLrScheduleArgs {
    /// The policy's learning rate over the run: annealed to 0 by a cosine over --steps, as
    /// the IQL implementation the paper built on does (LiRE's, from CORL: CosineAnnealingLR on
    /// the actor; XQL's code, from IQL's, too), or constant (Table 7 names only the rate).
    /// Cosine is the default: on 11 paired PVO cells of the medium-expert grid it was >= the
    /// constant rate on 9 (mean final success 89.1 vs 87.3 %), keeping the policy out of late
    /// dips; on slow dial-turn it cost PVO 16 points (docs/results/pvo-stability.md, stage 4).
    #[arg(long, value_enum, default_value_t = ActorLrSchedule::Cosine)]
    pub(crate) actor_lr_schedule: ActorLrSchedule,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum ActorLrSchedule {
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
pub(crate) struct PairArgs {
    /// Unlabelled segment pairs per batch.
    #[arg(long, default_value_t = 16)]
    pub(crate) pairs: usize,
    /// Steps per segment of the value alignment loss's unlabelled pairs (the preference
    /// labels keep the length they were sampled with, see `pbrl-data pairs --segment-len`).
    /// The paper uses its preference length, 25; shorter segments pin Q's step-to-step
    /// variation better (docs/results/pvo-stability.md).
    #[arg(long, default_value_t = 25)]
    pub(crate) segment_len: u32,
}

impl PairArgs {
    fn check(&self) -> Result<()> {
        if self.pairs == 0 || self.segment_len == 0 {
            bail!("--pairs and --segment-len must be at least 1");
        }
        Ok(())
    }
}

/// Everything `pbrl train AGENT` does around the agent: checks, the run loop, the summary.
pub(crate) fn train_agent<A: pbrl_learn::agent::Agent>(a: TrainArgs, learn: Learn, quiet: bool, name: &str, make: impl FnOnce(usize, usize, tch::Device) -> tch::Result<A>) -> Result<()> {
    if a.resume && !a.output.join("config.json").exists() {
        bail!("{}: nothing to resume (no run there)", a.output.display());
    }
    if a.output.exists() && !a.force && !a.resume {
        bail!("{}: output exists (use --resume to continue it, --force to replace it)", a.output.display());
    }
    if !a.resume {
        pbrl_store::check_output_path(&a.output, true)?;
    }
    if a.steps == 0 || a.batch == 0 {
        bail!("--steps and --batch must be at least 1");
    }
    let device = a.compute.apply()?;
    let reader = StoreReader::open(&a.store).with_context(|| format!("failed to open store '{}'", a.store.display()))?;
    let model = match &learn {
        Learn::Model(p) => Some(RewardModel::load(p, device).with_context(|| format!("failed to load reward model '{}'", p.display()))?),
        Learn::TrueReward | Learn::Labels(_) => None,
    };
    // IPL's replay holds the store's reward, which it never reads
    let (reward_label, prefs) = match &learn {
        Learn::Model(p) => (p.display().to_string(), None),
        Learn::TrueReward => (pbrl_learn::run::TRUE_REWARD_LABEL.to_string(), None),
        Learn::Labels(p) => (format!("none: {name} learns from the labels of {}", p.display()), Some(p.display().to_string())),
    };
    let reward = model.as_ref().map_or(pbrl_learn::run::RewardSource::Store, pbrl_learn::run::RewardSource::Model);
    let memory_bytes = pbrl_learn::run::parse_size(&a.memory).context("--memory")?;
    let reward_scale: pbrl_learn::run::RewardScale = a.reward_scale.into();
    // a reward model's r̂ over this store, kept beside the model for the next run of it
    let saved_reward = match &learn {
        Learn::Model(p) => Some(pbrl_learn::reward_cache::SavedRewardKey::for_model(p, &pbrl_pairs::prefs::manifest_sha256(reader.manifest()))?),
        Learn::TrueReward | Learn::Labels(_) => None,
    };
    let opts = pbrl_learn::run::RunOptions { steps: a.steps, seed: a.seed, log_every: a.log_every, memory_bytes, refresh_every: a.refresh_every, checkpoint_every: a.checkpoint_every, resume: a.resume, reward_model: reward_label, eval_every: if a.eval.is_some() { a.eval_every } else { 0 }, reward_scale, flush_denormals: a.compute.flush_denormals, prefs, saved_reward };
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
    let bar = pbrl_cli::bar(a.steps as u64, &format!("{{spinner}} {} [{{bar:30}}] {{pos}}/{{len}} steps ({{per_sec}}, {{eta}}) {{msg}}", name.to_lowercase()), quiet || a.json);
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
        v["peak_rss_bytes"] = pbrl_cli::peak_rss_bytes().into();
        outln!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        outln!("wrote {}: {} {name} steps at {:.1} steps/s", a.output.display(), summary.steps, summary.steps_per_second);
    }
    Ok(())
}


/// Runs `pbrl train AGENT`.
pub(crate) fn run(t: Train, quiet: bool) -> Result<()> {
    match t {
        Train::Reward(a) => reward::run(a, quiet),
        Train::Pvo(a) => pvo::run(a, quiet),
        Train::Iql(a) => iql::run(a, quiet),
        Train::Ipl(a) => ipl::run(a, quiet),
        Train::Xql(a) => xql::run(a, quiet),
        Train::Td3bc(a) => td3bc::run(a, quiet),
        Train::Dppo(a) => dppo::run(a, quiet),
        Train::Appo(a) => appo::run(a, quiet, pbrl_learn::agents::appo::Alignment::L1),
        Train::Pac(a) => appo::run(a, quiet, pbrl_learn::agents::appo::Alignment::Squared),
        Train::Dynamics(a) => dynamics::run(a, quiet),
    }
}
