use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use pbrl_sim::bridge::BridgeLocation;
use pbrl_sim::collect::{self, CollectOptions, Recipe};
use pbrl_store::{StoreWriter, StoreWriterOptions};
use std::path::PathBuf;

#[derive(Clone, Copy, ValueEnum)]
pub enum RecipeArg {
    /// The task's scripted expert on its fixed layout.
    Expert,
    /// The task's expert on randomised layouts and goals.
    GoalExpert,
    /// Experts of other tasks.
    CrossExpert,
    /// Uniform random actions.
    Random,
    /// Expert action with probability 0.5, else random.
    EpsGreedy,
    /// The paper's mix: 50 expert, 50 goal-expert, 100 cross-expert, 200 random, 200 eps-greedy per 600, noise std 1.
    MediumExpert,
}

/// Flags of `pbrl-data collect`.
#[derive(Args)]
pub struct CollectArgs {
    /// Environment, e.g. metaworld:drawer-open-v3.
    #[arg(long)]
    pub env: String,
    /// What acts in the episodes.
    #[arg(long, value_enum)]
    pub recipe: RecipeArg,
    /// Episodes (medium-expert: 600, scaled keeping its ratios; others: 10).
    #[arg(long)]
    pub episodes: Option<u32>,
    /// Seed: the same seed gives the same store.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Std of the Gaussian noise added to every action before clipping (medium-expert: 1.0, others: 0).
    #[arg(long)]
    pub noise: Option<f64>,
    /// Simulator processes stepping in parallel.
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// Output store (NAME.mcap or a Parquet directory).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Leave out the per-step simulator state (the `sim_state` column that lets `pbrl-data
    /// label` render segments again; about 160 floats a step on Meta-World).
    #[arg(long)]
    pub no_sim_state: bool,
    /// Overwrite OUTPUT if it exists.
    #[arg(long)]
    pub force: bool,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: CollectArgs, quiet: bool) -> Result<()> {
    pbrl_store::check_output_path(&args.output, args.force)?;
    let recipe = match args.recipe {
        RecipeArg::Expert => Recipe::Expert,
        RecipeArg::GoalExpert => Recipe::GoalExpert,
        RecipeArg::CrossExpert => Recipe::CrossExpert,
        RecipeArg::Random => Recipe::Random,
        RecipeArg::EpsGreedy => Recipe::EpsGreedy,
        RecipeArg::MediumExpert => Recipe::MediumExpert,
    };
    let opts = CollectOptions { env: args.env.clone(), recipe, episodes: args.episodes, seed: args.seed, noise_std: args.noise, workers: args.workers.max(1), record_state: !args.no_sim_state };
    let plan = collect::plan(recipe, args.episodes);
    let mut composition = std::collections::BTreeMap::<&str, u64>::new();
    for b in &plan {
        *composition.entry(b.label()).or_default() += 1;
    }
    let loc = BridgeLocation::find()?;
    let bar = pbrl_cli::bar(plan.len() as u64, "{spinner} collecting [{bar:30}] {pos}/{len} episodes ({per_sec}, {eta})", quiet || args.json);
    let writer: std::cell::RefCell<Option<StoreWriter>> = std::cell::RefCell::new(None);
    let (mut successes, mut transitions) = (0u64, 0u64);
    let started = std::time::Instant::now();
    let extra = serde_json::json!({
        "env": args.env, "recipe": recipe, "episodes": plan.len(), "seed": args.seed,
        "noise_std": opts.noise(), "composition": composition,
        "simulator": "metaworld==3.1.1, mujoco==3.3.0 (tools/sim_bridge.py)",
    });
    let out = &args.output;
    let force = args.force;
    let env = args.env.clone();
    collect::collect(
        &loc,
        &opts,
        &mut |dims| {
            let mut o = StoreWriterOptions::new(dims.obs_dim, dims.action_dim).with_env(Some(env.clone())).with_force(force).with_sim_state(dims.sim_state);
            o.extra.insert("collection".into(), extra.clone());
            *writer.borrow_mut() = Some(StoreWriter::create(out, o)?);
            Ok(())
        },
        &mut |ep| {
            successes += ep.success.as_ref().is_some_and(|s| s.iter().any(|&b| b)) as u64;
            transitions += ep.len() as u64;
            bar.inc(1);
            writer.borrow_mut().as_mut().expect("created when dims were known").write_episode(&ep)?;
            Ok(())
        },
    )
    .with_context(|| format!("failed to collect {} on {}", args.env, out.display()))?;
    bar.finish_and_clear();
    let summary = writer.into_inner().expect("created").finish().with_context(|| format!("failed to finish '{}'", out.display()))?;
    let secs = started.elapsed().as_secs_f64();
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&serde_json::json!({ "output": summary, "success_rate": successes as f64 / summary.episodes as f64, "seconds": secs, "composition": composition }))?);
    } else {
        outln!(
            "wrote {}: {} episodes, {} transitions of {} in {:.1} s; success in {} of {} episodes",
            summary.path.display(), summary.episodes, transitions, args.env, secs, successes, summary.episodes
        );
    }
    Ok(())
}
