//! `results.csv` (one row per run), `results.md` (mean ± std over seeds in the layout of the
//! paper's tables) and the learning-curve plots.
use crate::plan::Plan;
use crate::result::RunResult;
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
    stats.get(&(dataset.to_string(), labels as u64, algorithm.to_string())).map_or_else(|| "–".into(), |&stats| mean_std(plan, stats))
}

/// `mean ± std`, with `(n/m)` when seeds are missing.
fn mean_std(plan: &Plan, (m, s, n): (f64, f64, usize)) -> String {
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

/// The plan's label counts from the fewest up: the order of the report's columns (the plan's
/// own order is the order the runner takes them in, e.g. the most informative first).
fn ascending_labels(plan: &Plan) -> Vec<usize> {
    let mut labels = plan.labels.clone();
    labels.sort_unstable();
    labels.dedup();
    labels
}

/// A table's header and rule: one column per (label count, algorithm).
fn table_head(plan: &Plan) -> String {
    let mut s = String::from("| Dataset |");
    let mut rule = String::from("|---|");
    for l in ascending_labels(plan) {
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
        for l in ascending_labels(plan) {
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
        for l in ascending_labels(plan) {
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
    s.push_str(&reference_tables(plan, runs));
    s.push_str("\n## Best evaluation during training\n\n");
    s.push_str(&table(plan, runs, Score::Best));
    s.push_str("\n## Drop from the best evaluation to the final one\n\n");
    let _ = writeln!(s, "Mean best minus mean final over the seeds found, in points of success rate (return for DMControl). A drop of more than {COLLAPSE_POINTS} points on a success-scored dataset is marked **collapse** (a cell collapses when its mean final success is not within {COLLAPSE_POINTS} points of its mean best evaluation).\n");
    s.push_str(&drop_table(plan, runs));
    s.push_str(&diverged_critics(runs));
    s.push_str(&store_copies(runs));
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

/// The section listing the datasets whose runs trained on more than one store: compared by
/// the content hash of the data where every run of the dataset records one (stores written
/// since 2026-12-25: then the runs saw different data), else by the store manifest (then the
/// store was made more than once, which does not say the data differ: a manifest records how
/// the store was made too, e.g. a collection's wall time). Empty when every dataset's runs saw
/// one store. Runs that record neither are left out.
fn store_copies(runs: &[RunResult]) -> String {
    let mut datasets: Vec<&str> = Vec::new();
    for r in runs {
        if !datasets.contains(&r.dataset.as_str()) {
            datasets.push(&r.dataset);
        }
    }
    let mut rows = String::new();
    for dataset in datasets {
        let of: Vec<&RunResult> = runs.iter().filter(|r| r.dataset == dataset && r.store_manifest_sha256.is_some()).collect();
        let by_content = !of.is_empty() && of.iter().all(|r| r.store_content_sha256.is_some());
        let mut copies: Vec<(&str, Vec<&RunResult>)> = Vec::new();
        for r in of {
            let key = if by_content { r.store_content_sha256.as_deref() } else { r.store_manifest_sha256.as_deref() }.unwrap_or_default();
            match copies.iter_mut().find(|(k, _)| *k == key) {
                Some((_, v)) => v.push(r),
                None => copies.push((key, vec![r])),
            }
        }
        if copies.len() < 2 {
            continue;
        }
        for (sha, rs) in copies {
            let names: Vec<String> = rs.iter().map(|r| format!("{} ({}) s{}", r.algorithm, r.labels, r.seed)).collect();
            let _ = writeln!(rows, "| {dataset} | {} | `{}…` | {} |", if by_content { "data (content hash)" } else { "store manifest" }, &sha[..sha.len().min(12)], names.join(", "));
        }
    }
    if rows.is_empty() {
        return String::new();
    }
    let mut s = String::from("\n## Datasets whose runs saw more than one store\n\n");
    s.push_str("These datasets' runs trained on different stores, by their `config.json`s. Compared by the content hash of the data (`store_content_sha256`, recorded for stores written since 2026-12-25), different hashes mean different data. Compared by the store manifest (`store_manifest_sha256`, where a run records no content hash), they mean the store was made more than once, not that the data differ: a manifest also records how the store was made (a SAC collection's wall time); a collection with the same recipe, seed and threads reproduces its data on one machine, and the results files say where a store made again elsewhere was compared with the first. The cells of the tables above mix the stores listed here.\n\n");
    s.push_str("| Dataset | Compared by | SHA-256 | Runs |\n|---|---|---|---|\n");
    s.push_str(&rows);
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
    for l in ascending_labels(plan) {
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

/// One published cell (of a `[[reference]]`) and the plan's own final score beside it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReferenceRow {
    /// The reference's `source`.
    pub source: String,
    /// Dataset.
    pub dataset: String,
    /// Label count.
    pub labels: usize,
    /// The plan's algorithm name.
    pub algorithm: String,
    /// The published mean and standard deviation (success in % or return).
    pub reference: [f64; 2],
    /// Ours: mean and standard deviation (ddof 0) of the final score over the seeds found,
    /// and their count; `None` while no run of the cell has finished.
    pub ours: Option<(f64, f64, usize)>,
}

/// The columns of `reference.csv`.
pub const REFERENCE_HEADER: &str = "source,dataset,labels,algorithm,reference_mean,reference_std,ours_mean,ours_std,ours_seeds";

/// Every `[[reference]]` cell with the plan's final score beside it: references in plan
/// order, then datasets and algorithms in plan order.
pub fn reference_rows(plan: &Plan, runs: &[RunResult]) -> Vec<ReferenceRow> {
    let stats = cell_stats(plan, runs, Score::Final);
    let mut rows = Vec::new();
    for r in &plan.references {
        for d in &plan.datasets {
            for a in &plan.algorithm_names {
                if let Some(&reference) = r.cells.get(&d.name).and_then(|c| c.get(a)) {
                    let ours = stats.get(&(d.name.clone(), r.labels as u64, a.clone())).copied();
                    rows.push(ReferenceRow { source: r.source.clone(), dataset: d.name.clone(), labels: r.labels, algorithm: a.clone(), reference, ours });
                }
            }
        }
    }
    rows
}

/// `reference.csv`: [`reference_rows`], the cells without a finished run with empty `ours_`
/// fields.
pub fn reference_csv(rows: &[ReferenceRow]) -> String {
    let quoted = |x: &str| if x.contains([',', '"', '\n']) { format!("\"{}\"", x.replace('"', "\"\"")) } else { x.to_string() };
    let mut s = String::from(REFERENCE_HEADER);
    s.push('\n');
    for r in rows {
        let ours = r.ours.map(|(m, sd, n)| format!("{m},{sd},{n}")).unwrap_or_else(|| ",,".into());
        let _ = writeln!(s, "{},{},{},{},{},{},{ours}", quoted(&r.source), r.dataset, r.labels, r.algorithm, r.reference[0], r.reference[1]);
    }
    s
}

/// The sections setting the final scores beside the plan's `[[reference]]` numbers, one
/// table per reference, with each algorithm's average over the datasets both sides have;
/// empty when the plan has no reference.
fn reference_tables(plan: &Plan, runs: &[RunResult]) -> String {
    let rows = reference_rows(plan, runs);
    if rows.is_empty() {
        return String::new();
    }
    let display = |name: &str| plan.algorithms.iter().find(|a| a.name() == name).map_or(name, |a| a.display()).to_string();
    let mut s = String::from("\n## Beside the published numbers\n\n");
    s.push_str("The final scores above beside published ones for the same dataset, label count and algorithm (the plan's `[[reference]]` tables). The difference is ours minus theirs, also in units of their standard deviation. Their budget and data may differ from ours: the source says how they were made.\n");
    for r in &plan.references {
        let _ = writeln!(s, "\n### {}\n", r.source);
        s.push_str("| Dataset | Algorithm (labels) | Ours | Theirs | Ours − theirs | In their std |\n|---|---|---|---|---|---|\n");
        let mine: Vec<&ReferenceRow> = rows.iter().filter(|x| x.source == r.source).collect();
        for x in &mine {
            let [m, sd] = x.reference;
            let (ours, diff, in_std) = match x.ours {
                Some(ours @ (o, _, _)) => {
                    let in_std = if sd > 0.0 { format!("{:+.1}", (o - m) / sd) } else { "–".into() };
                    (mean_std(plan, ours), format!("{:+.1}", o - m), in_std)
                }
                None => ("–".into(), "–".into(), "–".into()),
            };
            let _ = writeln!(s, "| {} | {} ({}) | {ours} | {m:.2} ± {sd:.2} | {diff} | {in_std} |", x.dataset, display(&x.algorithm), x.labels);
        }
        // averages as the paper's tables give them, never mixing success rates with returns
        for (success, kind) in [(true, "success-scored"), (false, "return-scored")] {
            for a in &plan.algorithm_names {
                let both: Vec<(f64, f64)> = mine.iter().filter(|x| &x.algorithm == a && plan.datasets.iter().any(|d| d.name == x.dataset && scores_success(&d.env) == success)).filter_map(|x| x.ours.map(|(o, _, _)| (o, x.reference[0]))).collect();
                if both.len() >= 2 {
                    let n = both.len() as f64;
                    let (o, m) = (both.iter().map(|p| p.0).sum::<f64>() / n, both.iter().map(|p| p.1).sum::<f64>() / n);
                    let _ = writeln!(s, "| average of {} {kind} datasets | {} ({}) | {o:.1} | {m:.2} | {:+.1} | |", both.len(), display(a), r.labels, o - m);
                }
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn published_numbers_are_set_beside_the_final_scores_of_the_same_cells() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.toml");
        let plan = "labels = [1000]\nalgorithms = [\"iql\", \"pvo\"]\nseeds = [0, 1, 2]\nsteps = 10\neval_every = 5\n\
            [[dataset]]\nname = \"a\"\nenv = \"metaworld:sweep-into-v3\"\nstore = \"s\"\n\
            [[dataset]]\nname = \"b\"\nenv = \"dmc:cheetah-run\"\nstore = \"s\"\n\
            [[dataset]]\nname = \"c\"\nenv = \"metaworld:drawer-open-v3\"\nstore = \"s\"\n\
            [[reference]]\nsource = \"Table 3, 5 seeds\"\nlabels = 1000\n\
            cells.a = { iql = [24.0, 5.97], pvo = [27.84, 4.36] }\ncells.b = { iql = [357.88, 17.46], pvo = [500.48, 41.6] }\ncells.c = { pvo = [100.0, 0.0] }\n";
        std::fs::write(&path, plan).unwrap();
        let plan = Plan::load(&path).unwrap();
        let run = |dataset: &str, algorithm: &str, seed: u64, success: f64, ret: f64| RunResult {
            dataset: dataset.into(),
            env: plan.datasets.iter().find(|d| d.name == dataset).unwrap().env.clone(),
            labels: 1000,
            algorithm: algorithm.into(),
            seed,
            steps: 10,
            final_success: success,
            best_success: success,
            final_return: ret,
            best_return: ret,
            reward_heldout_accuracy: None,
            wall_seconds: 1.0,
            resumed: false,
            curve: vec![],
            health: None,
            store_manifest_sha256: None,
            store_content_sha256: None,
        };
        let runs = [
            run("a", "iql", 0, 0.72, 1.0),
            run("a", "iql", 1, 0.72, 1.0),
            run("a", "pvo", 0, 0.68, 1.0),
            run("a", "pvo", 1, 0.96, 1.0),
            run("a", "pvo", 2, 0.82, 1.0),
            run("b", "pvo", 0, 0.0, 400.0),
            run("b", "pvo", 1, 0.0, 500.0),
            run("c", "pvo", 0, 1.0, 1.0),
            run("c", "pvo", 1, 1.0, 1.0),
            run("c", "pvo", 2, 1.0, 1.0),
        ];
        let md = markdown(&plan, &runs);
        let section = md.split("## Beside the published numbers").nth(1).unwrap_or_else(|| panic!("no reference section:\n{md}"));
        // by hand: a/pvo 68, 96, 82 → mean 82, std √((14² + 14² + 0)/3) = 11.43; 82 − 27.84 =
        // 54.16 = 12.42 of their 4.36; a/iql 72 − 24 = 48 = 8.04 × 5.97; b/pvo 450 ± 50 over 2
        // seeds, 450 − 500.48 = −50.48 = −1.21 × 41.6; pvo's success-scored average (82 +
        // 100)/2 = 91 against (27.84 + 100)/2 = 63.92
        for line in [
            "### Table 3, 5 seeds",
            "| a | IQL (1000) | 72.0 ± 0.0 (2/3) | 24.00 ± 5.97 | +48.0 | +8.0 |",
            "| a | PVO (1000) | 82.0 ± 11.4 | 27.84 ± 4.36 | +54.2 | +12.4 |",
            "| b | IQL (1000) | – | 357.88 ± 17.46 | – | – |",
            "| b | PVO (1000) | 450.0 ± 50.0 (2/3) | 500.48 ± 41.60 | -50.5 | -1.2 |",
            "| c | PVO (1000) | 100.0 ± 0.0 | 100.00 ± 0.00 | +0.0 | – |",
            "| average of 2 success-scored datasets | PVO (1000) | 91.0 | 63.92 | +27.1 | |",
        ] {
            assert!(section.lines().any(|l| l == line), "missing {line:?} in\n{section}");
        }
        // one dataset only: no average; returns never averaged with success rates
        assert!(!section.contains("average of 2 success-scored datasets | IQL") && !section.contains("return-scored"), "{section}");
        let csv = reference_csv(&reference_rows(&plan, &runs));
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], REFERENCE_HEADER);
        assert_eq!(lines.len(), 1 + 5);
        assert!(lines.contains(&"\"Table 3, 5 seeds\",b,1000,iql,357.88,17.46,,,"), "{csv}");
        assert!(lines.contains(&"\"Table 3, 5 seeds\",b,1000,pvo,500.48,41.6,450,50,2"), "{csv}");
        // no [[reference]]: no section
        let mut bare = plan.clone();
        bare.references.clear();
        assert!(!markdown(&bare, &runs).contains("Beside the published numbers"));
    }
    #[test]
    fn runs_on_different_copies_of_a_dataset_are_listed() {
        let run = |dataset: &str, algorithm: &str, seed: u64, manifest: Option<&str>, content: Option<&str>| RunResult {
            dataset: dataset.into(),
            env: "metaworld:drawer-open-v3".into(),
            labels: 1000,
            algorithm: algorithm.into(),
            seed,
            steps: 10,
            final_success: 0.5,
            best_success: 0.5,
            final_return: 1.0,
            best_return: 1.0,
            reward_heldout_accuracy: None,
            wall_seconds: 1.0,
            resumed: false,
            curve: vec![],
            health: None,
            store_manifest_sha256: manifest.map(str::to_string),
            store_content_sha256: content.map(str::to_string),
        };
        let (old, new, data) = (Some("207bf001aaaaaaaaaaaaaaaa"), Some("c72fbd6cbbbbbbbbbbbbbbbb"), Some("0123456789abcdefabcdef"));
        let runs = vec![
            // a: runs without content hashes, on two makings: compared by manifest
            run("a", "iql", 0, old, None),
            run("a", "pvo", 0, old, None),
            run("a", "ipl", 0, new, data),
            run("a", "dppo", 1, None, None),
            // b: two makings of the same data: one store by content
            run("b", "iql", 0, old, data),
            run("b", "pvo", 0, new, data),
            // c: different data
            run("c", "iql", 0, old, data),
            run("c", "pvo", 0, old, Some("fedcba9876543210fedcba")),
        ];
        let s = store_copies(&runs);
        assert!(s.contains("## Datasets whose runs saw more than one store"), "{s}");
        let rows: Vec<&str> = s.lines().filter(|l| l.starts_with("| a |") || l.starts_with("| b |") || l.starts_with("| c |")).collect();
        assert_eq!(
            rows,
            [
                "| a | store manifest | `207bf001aaaa…` | iql (1000) s0, pvo (1000) s0 |",
                "| a | store manifest | `c72fbd6cbbbb…` | ipl (1000) s0 |",
                "| c | data (content hash) | `0123456789ab…` | iql (1000) s0 |",
                "| c | data (content hash) | `fedcba987654…` | pvo (1000) s0 |",
            ]
        );
        // one store per dataset (or none recorded): no section
        assert_eq!(store_copies(&runs[4..6]), "");
        assert_eq!(store_copies(&[run("a", "iql", 0, None, None), run("a", "pvo", 0, old, None)]), "");
    }

    #[test]
    fn label_columns_run_from_the_fewest_labels_up_whatever_the_plans_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.toml");
        let plan = "labels = [100, 1000, 50]\nalgorithms = [\"iql\"]\nseeds = [0]\nsteps = 10\neval_every = 5\n\
            [[dataset]]\nname = \"a\"\nenv = \"metaworld:sweep-into-v3\"\nstore = \"s\"\n";
        std::fs::write(&path, plan).unwrap();
        let plan = Plan::load(&path).unwrap();
        assert_eq!(plan.labels, [100, 1000, 50], "the runner's order is the plan's");
        let head = table_head(&plan);
        assert_eq!(head.lines().next().unwrap(), "| Dataset | IQL (50) | IQL (100) | IQL (1000) |");
    }
}
