//! `results.csv` (one row per run), `results.md` (mean ± std over seeds in the layout of the
//! paper's tables) and the learning-curve plots.
use crate::plan::Plan;
use crate::runner::RunResult;
use std::fmt::Write as _;

/// The columns of `results.csv`.
pub const CSV_HEADER: &str = "dataset,env,labels,algorithm,seed,steps,final_success,best_success,final_return,best_return,reward_heldout_accuracy,wall_seconds,resumed";

/// `results.csv`: one row per finished run, in plan order.
pub fn csv(runs: &[RunResult]) -> String {
    let mut s = String::from(CSV_HEADER);
    s.push('\n');
    for r in runs {
        let acc = r.reward_heldout_accuracy.map(|a| format!("{a}")).unwrap_or_default();
        let _ = writeln!(s, "{},{},{},{},{},{},{},{},{},{},{},{:.1},{}", r.dataset, r.env, r.labels, r.algorithm, r.seed, r.steps, r.final_success, r.best_success, r.final_return, r.best_return, acc, r.wall_seconds, r.resumed);
    }
    s
}

/// The columns of `curves.csv`.
pub const CURVES_HEADER: &str = "dataset,labels,algorithm,seed,step,eval_success,eval_return";

/// `curves.csv`: every evaluation of every finished run, in plan and step order.
pub fn curves_csv(runs: &[RunResult]) -> String {
    let mut s = String::from(CURVES_HEADER);
    s.push('\n');
    for r in runs {
        for p in &r.curve {
            let _ = writeln!(s, "{},{},{},{},{},{},{}", r.dataset, r.labels, r.algorithm, r.seed, p.step, p.success, p.episode_return);
        }
    }
    s
}

/// Whether a dataset's environment scores by success rate (Meta-World) or return (DMControl).
pub fn scores_success(env: &str) -> bool {
    !env.starts_with("dmc:")
}

/// Mean, population standard deviation (ddof 0) and seed count of a score per
/// (dataset, labels, algorithm): one polars group-by over the finished runs.
type CellStats = std::collections::HashMap<(String, u64, String), (f64, f64, usize)>;

fn cell_stats(plan: &Plan, runs: &[RunResult], what: Score) -> CellStats {
    use pbrl_query::polars::prelude::*;
    let score = |r: &RunResult| {
        let success = plan.datasets.iter().find(|d| d.name == r.dataset).is_none_or(|d| scores_success(&d.env));
        match (success, what) {
            (true, Score::Final) => 100.0 * r.final_success,
            (true, Score::Best) => 100.0 * r.best_success,
            (false, Score::Final) | (_, Score::FinalReturn) => r.final_return,
            (false, Score::Best) => r.best_return,
        }
    };
    let stats = df!(
        "dataset" => runs.iter().map(|r| r.dataset.as_str()).collect::<Vec<_>>(),
        "labels" => runs.iter().map(|r| r.labels as u64).collect::<Vec<_>>(),
        "algorithm" => runs.iter().map(|r| r.algorithm.as_str()).collect::<Vec<_>>(),
        "score" => runs.iter().map(score).collect::<Vec<_>>(),
    )
    .and_then(|df| df.lazy().group_by([col("dataset"), col("labels"), col("algorithm")]).agg([col("score").mean().alias("mean"), col("score").std(0).alias("std"), len().cast(DataType::UInt64).alias("n")]).collect());
    let df = stats.expect("a group-by over fixed in-memory columns");
    use pbrl_query::{column_f64, column_str, column_u64};
    let (d, l, a) = (column_str(&df, "dataset"), column_u64(&df, "labels"), column_str(&df, "algorithm"));
    let (m, s, n) = (column_f64(&df, "mean"), column_f64(&df, "std"), column_u64(&df, "n"));
    (0..df.height())
        .map(|i| {
            let key = (d[i].clone().unwrap_or_default(), l[i].unwrap_or(0), a[i].clone().unwrap_or_default());
            (key, (m[i].unwrap_or(f64::NAN), s[i].unwrap_or(0.0), n[i].unwrap_or(0) as usize))
        })
        .collect()
}

/// A table cell: mean ± std of the final (or best) score over the seeds found, in percent
/// for success rates; `n/m` appended when seeds are missing.
fn cell(plan: &Plan, stats: &CellStats, dataset: &str, labels: usize, algorithm: &str) -> String {
    let Some(&(m, s, n)) = stats.get(&(dataset.to_string(), labels as u64, algorithm.to_string())) else {
        return "–".into();
    };
    let mut c = format!("{m:.1} ± {s:.1}");
    if n < plan.seeds.len() {
        let _ = write!(c, " ({n}/{})", plan.seeds.len());
    }
    c
}

/// Which number a table shows.
#[derive(Debug, Clone, Copy)]
enum Score {
    /// Success (Meta-World) or return (DMControl) at the last evaluation.
    Final,
    /// The best evaluation.
    Best,
    /// The return at the last evaluation, for every environment.
    FinalReturn,
}

/// A table's header and rule: one column per (label count, algorithm).
fn table_head(plan: &Plan) -> String {
    let mut s = String::from("| Dataset |");
    let mut rule = String::from("|---|");
    for l in &plan.labels {
        for a in &plan.algorithms {
            let _ = write!(s, " {} ({l}) |", a.display());
            rule.push_str("---|");
        }
    }
    format!("{s}\n{rule}\n")
}

fn table(plan: &Plan, runs: &[RunResult], what: Score) -> String {
    let stats = cell_stats(plan, runs, what);
    let mut s = table_head(plan);
    for d in &plan.datasets {
        let unit = if scores_success(&d.env) || matches!(what, Score::FinalReturn) { "" } else { " (return)" };
        let _ = write!(s, "| {}{unit} |", d.name);
        for &l in &plan.labels {
            for a in &plan.algorithms {
                let _ = write!(s, " {} |", cell(plan, &stats, &d.name, l, a.name()));
            }
        }
        s.push('\n');
    }
    s
}

/// Points of success rate between a cell's mean best and mean final evaluation from which the
/// report marks it a collapse.
pub const COLLAPSE_POINTS: f64 = 20.0;

/// Mean best − mean final of every cell (the same seeds on both sides: a run's best and final
/// come from the same curve).
fn drop_table(plan: &Plan, runs: &[RunResult]) -> String {
    let (fin, best) = (cell_stats(plan, runs, Score::Final), cell_stats(plan, runs, Score::Best));
    let mut s = table_head(plan);
    for d in &plan.datasets {
        let success = scores_success(&d.env);
        let _ = write!(s, "| {}{} |", d.name, if success { "" } else { " (return)" });
        for &l in &plan.labels {
            for a in &plan.algorithms {
                let key = (d.name.clone(), l as u64, a.name().to_string());
                let c = match (fin.get(&key), best.get(&key)) {
                    (Some(&(f, _, _)), Some(&(b, _, _))) => {
                        let drop = b - f;
                        if success && drop > COLLAPSE_POINTS { format!("{drop:.1} **collapse**") } else { format!("{drop:.1}") }
                    }
                    _ => "–".into(),
                };
                let _ = write!(s, " {c} |");
            }
        }
        s.push('\n');
    }
    s
}

/// `results.md`.
pub fn markdown(plan: &Plan, runs: &[RunResult]) -> String {
    let mut s = format!("# {}\n\n", plan.name.as_deref().unwrap_or("Experiment results"));
    let planned = plan.run_jobs().len();
    let _ = writeln!(
        s,
        "{} of {planned} runs finished. {} gradient steps per run, evaluated every {} steps on {} episodes; reward models trained {} epochs on labels from the `{}` teacher (segments of {}).\n",
        runs.len(),
        plan.steps,
        plan.eval_every,
        plan.eval_episodes,
        plan.reward_epochs,
        plan.teacher,
        plan.segment_len
    );
    let _ = writeln!(s, "Cells: mean ± standard deviation (population, ddof 0) over seeds {:?} of the success rate in % (Meta-World) or the return (DMControl); columns are algorithm (label count).\n", plan.seeds);
    s.push_str("## Final evaluation (after the last step)\n\n");
    s.push_str(&table(plan, runs, Score::Final));
    s.push_str("\n## Best evaluation during training\n\n");
    s.push_str(&table(plan, runs, Score::Best));
    s.push_str("\n## Drop from the best evaluation to the final one\n\n");
    let _ = writeln!(s, "Mean best minus mean final over the seeds found, in points of success rate (return for DMControl). A drop of more than {COLLAPSE_POINTS} points on a success-scored dataset is marked **collapse** (issue 10's definition: a cell collapses when its mean final success is not within {COLLAPSE_POINTS} points of its mean best evaluation).\n");
    s.push_str(&drop_table(plan, runs));
    s.push_str(&diverged_critics(runs));
    s.push_str("\n## Mean return at the final evaluation\n\n");
    s.push_str(&table(plan, runs, Score::FinalReturn));
    let rows = iqm_rows(plan, runs);
    if !rows.is_empty() {
        s.push_str("\n## Interquartile mean over the success-scored datasets\n\n");
        let _ = writeln!(s, "The IQM (mean of the middle half) of the final success rates in % of every run of an algorithm, with its 95 % stratified-bootstrap confidence interval ({BOOTSTRAP_REPS} resamples of each dataset's seeds; Agarwal et al. 2021, as the paper's Fig. 3). Only algorithms with runs on every such dataset are aggregated.\n");
        s.push_str("| Algorithm (labels) | IQM | 95 % CI | runs |\n|---|---|---|---|\n");
        for r in &rows {
            let _ = writeln!(s, "| {} | {:.1} | [{:.1}, {:.1}] | {} |", r.label, r.ci.point, r.ci.lo, r.ci.hi, r.runs);
        }
    }
    s
}

/// The section listing the runs whose critic left the range every value of its reward lies
/// in ([`crate::health::value_bounds`]); empty when none did.
fn diverged_critics(runs: &[RunResult]) -> String {
    let left: Vec<_> = runs.iter().filter_map(|r| r.health.as_ref().and_then(|h| Some((r, h.q_left_bounds_at?, h.value_bounds?, h.q_mean_range?)))).collect();
    if left.is_empty() {
        return String::new();
    }
    let mut s = String::from("\n## Critics that diverged\n\n");
    let _ = writeln!(
        s,
        "Runs whose mean target Q left the range [min(r̂, 0), max(r̂, 0)] / (1 − γ) that every value of their scaled reward lies in, by more than {:.0} % of its width (`pbrl report RUN_DIR` draws their curves): {} of {} runs.\n",
        crate::health::VALUE_BOUNDS_SLACK * 100.0,
        left.len(),
        runs.len()
    );
    s.push_str("| Dataset | Labels | Algorithm | Seed | Left the range at step | Mean target Q, min … max | Range |\n|---|---|---|---|---|---|---|\n");
    for (r, step, [lo, hi], [q_lo, q_hi]) in left {
        let _ = writeln!(s, "| {} | {} | {} | {} | {step:.0} | {q_lo:.1} … {q_hi:.1} | [{lo:.0}, {hi:.0}] |", r.dataset, r.labels, r.algorithm, r.seed);
    }
    s
}

/// Bootstrap resamples of the IQM intervals.
pub const BOOTSTRAP_REPS: usize = 2000;

/// One algorithm's aggregate over the datasets.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IqmRow {
    /// `PVO (1000)`.
    pub label: String,
    /// IQM and interval, success in %.
    pub ci: crate::aggregate::Interval,
    /// Runs aggregated.
    pub runs: usize,
}

/// The IQM of every (algorithm, label count) over the success-scored datasets, for those
/// with at least one finished run on each of them.
pub fn iqm_rows(plan: &Plan, runs: &[RunResult]) -> Vec<IqmRow> {
    let datasets: Vec<&str> = plan.datasets.iter().filter(|d| scores_success(&d.env)).map(|d| d.name.as_str()).collect();
    let mut rows = Vec::new();
    for &l in &plan.labels {
        for a in &plan.algorithms {
            let tasks: Vec<Vec<f64>> = datasets.iter().map(|d| runs.iter().filter(|r| r.dataset == *d && r.labels == l && r.algorithm == a.name()).map(|r| 100.0 * r.final_success).collect()).collect();
            if datasets.is_empty() || tasks.iter().any(Vec::is_empty) {
                continue;
            }
            let ci = crate::aggregate::iqm_with_ci(&tasks, BOOTSTRAP_REPS, 0);
            rows.push(IqmRow { label: format!("{} ({l})", a.display()), ci, runs: tasks.iter().map(Vec::len).sum() });
        }
    }
    rows
}
