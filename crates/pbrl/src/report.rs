//! `pbrl report`: runs' health drawn as one PNG, and a stability summary per run.
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;

/// Flags of `pbrl report`.
#[derive(Args)]
pub(crate) struct ReportArgs {
    /// Run directories (each with metrics.jsonl), one line each in every panel.
    #[arg(required = true)]
    pub(crate) runs: Vec<PathBuf>,
    /// Output PNG.
    #[arg(short, long, default_value = "health.png")]
    pub(crate) output: PathBuf,
    /// Title (default: the run directories' names).
    #[arg(long)]
    pub(crate) title: Option<String>,
    /// Print each run's stability summary as JSON on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

pub(crate) fn run(a: ReportArgs) -> Result<()> {
    if a.output.extension().and_then(|e| e.to_str()) != Some("png") {
        bail!("{}: the output must end in .png", a.output.display());
    }
    pbrl_store::check_output_path(&a.output, true)?; // the plot is redrawn over an old one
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
    pbrl_cli::errln!("wrote {} ({} runs)", path.display(), runs.len());
    Ok(())
}
