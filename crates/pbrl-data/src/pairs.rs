use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use pbrl_pairs::prefs::{self, PairsOptions, PrefRow, DEFAULT_SEGMENT_LEN};
use pbrl_pairs::segments::StartMode;
use pbrl_pairs::teacher::{self, Teacher};
use pbrl_store::StoreReader;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, ValueEnum, PartialEq)]
pub enum TeacherArg {
    /// Undiscounted returns; tie (0.5) when |R0 - R1| <= --tie-threshold.
    Oracle,
    /// Bradley-Terry: segment 1 preferred with probability sigmoid(beta (R1 - R0)).
    Stochastic,
    /// Strict oracle label flipped with probability --epsilon.
    Mistake,
    /// Pairs whose returns are both below --skip-threshold are dropped.
    Skip,
    /// Tie when |R0 - R1| < --equal-threshold.
    Equal,
    /// Returns weighted gamma^(L-1-t): later steps count more.
    Myopic,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum StartModeArg {
    /// Every segment inside an episode (starts 0..=n-L).
    Uniform,
    /// LiRE/APPO's randint(0, n-L): never starts at n-L.
    Lire,
}

/// Flags of `pbrl-data pairs`.
#[derive(Args)]
pub struct PairsArgs {
    /// The trajectory store to draw segments from.
    pub store: PathBuf,
    /// Output preference set (Parquet file).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Number of labelled pairs to produce.
    #[arg(short = 'n', long = "pairs", required_unless_present = "labels")]
    pub pairs: Option<u64>,
    /// Steps per segment.
    #[arg(long, default_value_t = DEFAULT_SEGMENT_LEN)]
    pub segment_len: u32,
    /// Scripted teacher that labels the pairs.
    #[arg(long, value_enum, default_value_t = TeacherArg::Oracle)]
    pub teacher: TeacherArg,
    /// Oracle tie threshold (default: 0.5 L for metaworld: stores, 0.05 L for dmc:, else 0).
    #[arg(long)]
    pub tie_threshold: Option<f64>,
    /// Stochastic teacher's rationality beta.
    #[arg(long, default_value_t = teacher::DEFAULT_BETA)]
    pub beta: f64,
    /// Mistake teacher's flip probability.
    #[arg(long, default_value_t = teacher::DEFAULT_EPSILON)]
    pub epsilon: f64,
    /// Skip teacher's return threshold (default: the oracle tie threshold).
    #[arg(long)]
    pub skip_threshold: Option<f64>,
    /// Equal teacher's tie threshold (default: the oracle tie threshold).
    #[arg(long)]
    pub equal_threshold: Option<f64>,
    /// Myopic teacher's discount gamma.
    #[arg(long, default_value_t = teacher::DEFAULT_GAMMA)]
    pub gamma: f64,
    /// Seed of the sampler and the teachers' noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Which segment starts are valid.
    #[arg(long, value_enum, default_value_t = StartModeArg::Uniform)]
    pub start_mode: StartModeArg,
    /// Never use a segment twice in the set (sampling without replacement).
    #[arg(long)]
    pub distinct: bool,
    /// Store the segments' observations and actions in the file.
    #[arg(long)]
    pub embed: bool,
    /// Take the labels from a file instead of a teacher: CSV with a header, or Parquet, with
    /// columns pair_id, episode_0, start_0, episode_1, start_1, label [, length]; or a
    /// Preference Transformer / DPPO `human_label/<dataset>/` folder (indices_*, indices_2_*,
    /// label_* pickles; their starts index the rows of d4rl.qlearning_dataset of the D4RL file
    /// the store was converted from, and --segment-len must be their query length); or IPL's
    /// feedback .npz (segments found in the store by their observations); or a Uni-RLHF
    /// platform export (its .zip or folder; the query length is the project's); or a
    /// labelling journal of `pbrl-data label` (one annotator's answers; skips dropped).
    #[arg(long, conflicts_with_all = ["pairs", "teacher"])]
    pub labels: Option<PathBuf>,
    /// The annotator whose answers to take from a labelling journal (needed when it has
    /// several).
    #[arg(long, requires = "labels")]
    pub annotator: Option<String>,
    /// Overwrite OUTPUT if it exists.
    #[arg(long)]
    pub force: bool,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

fn teacher_from(args: &PairsArgs, env: Option<&str>) -> Result<Teacher> {
    let tie = args.tie_threshold.unwrap_or_else(|| teacher::default_tie_threshold(env, args.segment_len));
    let finite = |name: &str, v: f64| if v.is_finite() { Ok(v) } else { bail!("--{name} must be finite") };
    Ok(match args.teacher {
        TeacherArg::Oracle => Teacher::Oracle { tie_threshold: finite("tie-threshold", tie)? },
        TeacherArg::Stochastic => Teacher::Stochastic { beta: finite("beta", args.beta)? },
        TeacherArg::Mistake => {
            if !(0.0..=1.0).contains(&args.epsilon) {
                bail!("--epsilon must be in [0, 1], got {}", args.epsilon);
            }
            Teacher::Mistake { epsilon: args.epsilon }
        }
        TeacherArg::Skip => Teacher::Skip { threshold: finite("skip-threshold", args.skip_threshold.unwrap_or(tie))? },
        TeacherArg::Equal => Teacher::Equal { threshold: finite("equal-threshold", args.equal_threshold.unwrap_or(tie))? },
        TeacherArg::Myopic => {
            if !(args.gamma > 0.0 && args.gamma <= 1.0) {
                bail!("--gamma must be in (0, 1], got {}", args.gamma);
            }
            Teacher::Myopic { gamma: args.gamma }
        }
    })
}

/// Reads a Preference Transformer / DPPO label folder as rows over `reader`'s store: each
/// start, a row of `d4rl.qlearning_dataset`, mapped to its episode and step.
fn read_pt_labels(dir: &Path, segment_len: u32, reader: &StoreReader) -> Result<Vec<PrefRow>> {
    let uni_rlhf = dir.join("meta_data.json").is_file() || dir.extension().is_some_and(|e| e == "zip");
    let (l, segment_len) = if uni_rlhf { pbrl_ingest::labels::read_uni_rlhf_export(dir)? } else { (pbrl_ingest::labels::read_pt_labels(dir)?, segment_len) };
    // the starts index d4rl.qlearning_dataset of one D4RL file; the mapping below holds for a
    // store that kept every row of it (a file with next_observations)
    let sources = &reader.manifest().sources;
    match sources.as_slice() {
        [s] if s.format == "d4rl-hdf5" && !s.notes.iter().any(|n| n.contains("dropped")) => {}
        [s] if s.format == "d4rl-hdf5" => bail!("{}: the store dropped rows of its D4RL file ({}): the labels' indices into d4rl.qlearning_dataset cannot be mapped onto it; convert the D4RL file again from a version with next_observations", dir.display(), s.notes.join("; ")),
        _ => bail!("{}: Preference Transformer / DPPO / Uni-RLHF indices are rows of d4rl.qlearning_dataset of one D4RL file, and the store was not converted from exactly one D4RL HDF5 file", dir.display()),
    }
    let index = reader.index();
    let episodes: Vec<(u32, bool)> = index.iter().map(|e| (e.length, e.truncated)).collect();
    let rows_in = |q: u64| -> Result<(u64, u32)> {
        let kept: u64 = episodes.iter().enumerate().map(|(i, &(len, t))| len as u64 - u64::from(t || i + 1 == episodes.len()).min(len as u64)).sum();
        let (pos, step) = pbrl_ingest::labels::qlearning_row(&episodes, q)
            .with_context(|| format!("{}: index {q} is beyond the {kept} rows of d4rl.qlearning_dataset that the store holds (labels of another dataset?)", dir.display()))?;
        // the segment's rows of d4rl.qlearning_dataset must be steps of one episode (a
        // segment across a left-out timeout row would run into the next episode there)
        let (len, truncated) = episodes[pos];
        let kept_here = len - u32::from(truncated || pos + 1 == episodes.len()).min(len);
        if step + segment_len > kept_here {
            bail!("{}: index {q}: a segment of {segment_len} steps from there leaves episode {} in d4rl.qlearning_dataset's rows (labels of another dataset, or another --segment-len?)", dir.display(), index[pos].episode_id);
        }
        Ok((index[pos].episode_id, step))
    };
    let mut rows = Vec::with_capacity(l.label.len());
    for (i, ((&a, &b), &label)) in l.start_0.iter().zip(&l.start_1).zip(&l.label).enumerate() {
        let ((e0, s0), (e1, s1)) = (rows_in(a)?, rows_in(b)?);
        rows.push(PrefRow { pair_id: i as u64, episode_0: e0, start_0: s0, episode_1: e1, start_1: s1, length: segment_len, label, return_0: 0.0, return_1: 0.0 });
    }
    Ok(rows)
}

/// Reads IPL's feedback `.npz` as rows over `reader`'s store: each segment found by its
/// observations (bit for bit after float32 rounding; the segment length is the file's).
fn read_ipl_labels(path: &Path, reader: &StoreReader) -> Result<Vec<PrefRow>> {
    let f = pbrl_ingest::labels::read_ipl_feedback(path)?;
    let m = reader.manifest();
    if f.obs_dim != m.obs_dim {
        bail!("{}: segments of {} observation values, the store has {} (labels of another dataset?)", path.display(), f.obs_dim, m.obs_dim);
    }
    let finder = pbrl_ingest::labels::SegmentFinder::new(reader)?;
    let (l, w) = (f.segment_len, f.segment_len * f.obs_dim);
    let index = reader.index();
    let mut rows = Vec::with_capacity(f.pairs);
    for i in 0..f.pairs {
        let mut at = [(0u64, 0u32); 2];
        for (side, obs) in [&f.obs_0, &f.obs_1].into_iter().enumerate() {
            let (pos, start) = finder.find(&obs[i * w..(i + 1) * w], l)?.with_context(|| format!("{}: pair {i}: segment {} matches no {l} consecutive steps of the store (labels of another dataset?)", path.display(), side + 1))?;
            at[side] = (index[pos].episode_id, start);
        }
        rows.push(PrefRow { pair_id: i as u64, episode_0: at[0].0, start_0: at[0].1, episode_1: at[1].0, start_1: at[1].1, length: l as u32, label: f.label[i], return_0: 0.0, return_1: 0.0 });
    }
    Ok(rows)
}

/// Reads outside labels from CSV (header row), Parquet, a Preference Transformer / DPPO /
/// Uni-RLHF label folder, or IPL's feedback `.npz`.
fn read_labels(path: &Path, default_len: u32, reader: &StoreReader, annotator: Option<&str>) -> Result<Vec<PrefRow>> {
    if pbrl_label::journal::is_journal(path) {
        return Ok(pbrl_label::journal::preference_rows(path, annotator, &prefs::manifest_sha256(reader.manifest()))?);
    }
    if annotator.is_some() {
        bail!("{}: --annotator is for a labelling journal (from `pbrl-data label`), and this is not one", path.display());
    }
    if path.is_dir() {
        return read_pt_labels(path, default_len, reader);
    }
    if path.extension().is_some_and(|e| e == "npz") {
        return read_ipl_labels(path, reader);
    }
    if path.extension().is_some_and(|e| e == "zip") {
        return read_pt_labels(path, default_len, reader);
    }
    let is_parquet = std::fs::File::open(path)
        .and_then(|mut f| {
            let mut m = [0u8; 4];
            std::io::Read::read_exact(&mut f, &mut m).map(|_| &m == b"PAR1")
        })
        .unwrap_or(false);
    if is_parquet {
        if let Ok(meta) = prefs::read_prefs_meta(path) {
            let ours = prefs::manifest_sha256(reader.manifest());
            if meta.store_manifest_sha256 != ours {
                bail!("{}: preference set was made on another store (manifest sha256 {} vs {ours})", path.display(), &meta.store_manifest_sha256[..12.min(meta.store_manifest_sha256.len())]);
            }
        }
        let file = std::fs::File::open(path).with_context(|| format!("{}", path.display()))?;
        let r = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
            .and_then(|b| b.build())
            .with_context(|| format!("{}: not a readable Parquet file", path.display()))?;
        let mut rows = Vec::new();
        for b in r {
            let b = b.with_context(|| format!("{}: corrupt Parquet file", path.display()))?;
            let b = if b.column_by_name("length").is_none() {
                let len = std::sync::Arc::new(arrow_array::UInt32Array::from(vec![default_len; b.num_rows()])) as arrow_array::ArrayRef;
                let mut fields: Vec<_> = b.schema().fields().iter().cloned().collect();
                fields.push(std::sync::Arc::new(arrow_schema_field("length")));
                let mut cols = b.columns().to_vec();
                cols.push(len);
                arrow_array::RecordBatch::try_new(std::sync::Arc::new(arrow_schema::Schema::new(fields)), cols)?
            } else {
                b
            };
            rows.extend(prefs::rows_from_batch(&b, path, false)?);
        }
        return Ok(rows);
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("failed to read labels '{}'", path.display()))?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else { bail!("{}: labels file is empty", path.display()) };
    let cols: Vec<String> = header.split(',').map(|c| c.trim().to_lowercase()).collect();
    let find = |name: &str| cols.iter().position(|c| c == name);
    let need = |name: &str| find(name).with_context(|| format!("{}: labels file has no '{name}' column (header: {header})", path.display()));
    let (ip, ie0, is0, ie1, is1, il) = (need("pair_id")?, need("episode_0")?, need("start_0")?, need("episode_1")?, need("start_1")?, need("label")?);
    let ilen = find("length");
    let mut rows = Vec::new();
    for (n, line) in lines {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |i: usize, what: &str| -> Result<&str> {
            f.get(i).copied().with_context(|| format!("{}: line {}: missing '{what}'", path.display(), n + 1))
        };
        let int = |i: usize, what: &str| -> Result<u64> {
            let v = get(i, what)?;
            v.parse().with_context(|| format!("{}: line {}: '{what}' is not a non-negative integer: {v:?}", path.display(), n + 1))
        };
        let label_text = get(il, "label")?;
        let label: f32 = label_text.parse().with_context(|| format!("{}: line {}: label is not a number: {label_text:?}", path.display(), n + 1))?;
        let small = |v: u64, what: &str| -> Result<u32> { u32::try_from(v).with_context(|| format!("{}: line {}: '{what}' too large", path.display(), n + 1)) };
        rows.push(PrefRow {
            pair_id: int(ip, "pair_id")?,
            episode_0: int(ie0, "episode_0")?,
            start_0: small(int(is0, "start_0")?, "start_0")?,
            episode_1: int(ie1, "episode_1")?,
            start_1: small(int(is1, "start_1")?, "start_1")?,
            length: match ilen { Some(i) => small(int(i, "length")?, "length")?, None => default_len },
            label,
            return_0: 0.0,
            return_1: 0.0,
        });
    }
    Ok(rows)
}

fn arrow_schema_field(name: &str) -> arrow_schema::Field {
    arrow_schema::Field::new(name, arrow_schema::DataType::UInt32, false)
}

pub fn run(args: PairsArgs, _quiet: bool) -> Result<()> {
    pbrl_store::check_output_path(&args.output, args.force)?;
    let shown = args.store.display().to_string();
    let reader = StoreReader::open(&args.store).with_context(|| format!("failed to open store '{shown}'"))?;
    let set = match &args.labels {
        Some(labels) => {
            let rows = read_labels(labels, args.segment_len, &reader, args.annotator.as_deref())?;
            prefs::preferences_from_labels(&reader, &shown, labels, rows, args.embed)?
        }
        None => {
            let teacher = teacher_from(&args, reader.manifest().env.as_deref())?;
            let opts = PairsOptions {
                pairs: args.pairs.expect("clap requires -n without --labels"),
                segment_len: args.segment_len,
                start_mode: match args.start_mode {
                    StartModeArg::Uniform => StartMode::Uniform,
                    StartModeArg::Lire => StartMode::Lire,
                },
                teacher,
                seed: args.seed,
                distinct: args.distinct,
                embed: args.embed,
            };
            if opts.pairs == 0 {
                bail!("-n/--pairs must be at least 1");
            }
            prefs::sample_preferences(&reader, &shown, &opts).with_context(|| format!("failed to sample pairs from '{shown}'"))?
        }
    };
    prefs::write_prefs(&args.output, &set, args.force).with_context(|| format!("failed to write '{}'", args.output.display()))?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&set.meta)?);
    } else {
        let ties = set.rows.iter().filter(|r| r.label == 0.5).count();
        outln!(
            "wrote {}: {} pairs of {} steps, teacher {}, {} ties{}",
            args.output.display(),
            set.rows.len(),
            set.meta.segment_len,
            set.teacher_name,
            ties,
            if set.meta.skipped_by_teacher > 0 { format!(", {} pairs skipped by the teacher", set.meta.skipped_by_teacher) } else { String::new() }
        );
        if set.meta.short_episodes > 0 {
            pbrl_cli::errln!("note: {} episodes are too short to hold a segment of {} steps", set.meta.short_episodes, set.meta.segment_len);
        }
    }
    Ok(())
}
