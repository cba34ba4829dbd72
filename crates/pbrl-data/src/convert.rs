use crate::progress::transitions_bar;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use pbrl_ingest::{open_source, Format, IngestOptions, Source, SourceInfo};
use pbrl_store::{StoreKind, StoreWriter, StoreWriterOptions};
use std::path::PathBuf;

#[derive(Clone, Copy, ValueEnum)]
pub enum FromFormat {
    /// LiRE / Choi et al. pickled replay buffer (dict of numpy arrays).
    LirePickle,
    /// IPL-style flat .npz log.
    IplNpz,
    /// D4RL HDF5 file.
    D4rlHdf5,
    /// Minari dataset directory (metadata.json + data/main_data.hdf5).
    Minari,
    /// pbrl MCAP store.
    Mcap,
    /// pbrl Parquet store directory.
    Parquet,
    /// LeRobot dataset directory (meta/info.json, data/chunk-*/*.parquet; format v2.1 or
    /// v3.0): obs = the numeric observation.* features, reward = next.reward, frames = the
    /// first image feature, else the first video feature decoded by ffmpeg (PATH or
    /// PBRL_FFMPEG).
    Lerobot,
}

impl From<FromFormat> for Format {
    fn from(f: FromFormat) -> Format {
        match f {
            FromFormat::LirePickle => Format::LirePickle,
            FromFormat::IplNpz => Format::IplNpz,
            FromFormat::D4rlHdf5 => Format::D4rlHdf5,
            FromFormat::Minari => Format::Minari,
            FromFormat::Mcap => Format::Mcap,
            FromFormat::Parquet => Format::Parquet,
            FromFormat::Lerobot => Format::LeRobot,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub enum ToFormat {
    /// Parquet store directory.
    Parquet,
    /// One MCAP file.
    Mcap,
    /// Export a store to a D4RL-style HDF5 file (observations, actions, rewards,
    /// next_observations, terminals, timeouts, infos/success), as CORL and d3rlpy read it.
    D4rlHdf5,
    /// Export a store to a Minari 0.5 dataset directory (OUT/data/metadata.json and
    /// main_data.hdf5), loadable by `minari.load_dataset` when OUT is
    /// $MINARI_DATASETS_PATH/NAMESPACE/NAME-vN.
    Minari,
    /// Export a store to a LiRE-style pickled dict of numpy arrays (dones = terminations,
    /// timeouts = other episode ends, success).
    LirePickle,
    /// Export a store to a LeRobot v3.0 dataset directory (meta/info.json, meta/episodes,
    /// meta/tasks.parquet, meta/stats.json, data/chunk-*/file-*.parquet) that
    /// LeRobotDataset(repo_id, root=OUT) loads; tasks are the episodes' source labels, camera
    /// frames an image feature.
    Lerobot,
}

impl ToFormat {
    /// The export format, for the targets that are not pbrl stores.
    fn export(self) -> Option<pbrl_export::ExportFormat> {
        match self {
            ToFormat::Parquet | ToFormat::Mcap => None,
            ToFormat::D4rlHdf5 => Some(pbrl_export::ExportFormat::D4rlHdf5),
            ToFormat::Minari => Some(pbrl_export::ExportFormat::Minari),
            ToFormat::LirePickle => Some(pbrl_export::ExportFormat::LirePickle),
            ToFormat::Lerobot => Some(pbrl_export::ExportFormat::LeRobot),
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub enum CompressionArg {
    /// zstd level 1.
    Zstd,
    /// Uncompressed.
    None,
}

/// Flags of `pbrl-data convert`.
#[derive(Args)]
pub struct ConvertArgs {
    /// Input files or directories, read in order into one store.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output store: NAME.mcap, or a directory for the Parquet flavour.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Input format (detected from the file when omitted).
    #[arg(long, value_enum)]
    pub from: Option<FromFormat>,
    /// Robot recordings (ROS 2 bags in MCAP, Foxglove protobuf or JSON MCAP logs) through a
    /// topic map: which fields make obs, action, reward, termination and camera frames, the
    /// tick, the alignment (last value or linear interpolation) and the episode splits
    /// (TOML; README "Robot recordings"). `pbrl-data inspect run.mcap` lists the topics and
    /// fields to map.
    #[arg(long, conflicts_with = "from")]
    pub map: Option<PathBuf>,
    /// Output flavour (default: from the output name). d4rl-hdf5, minari and lire-pickle
    /// export one pbrl store to the formats other tools load; converting the export back
    /// gives the store's episodes bit for bit (D4RL and LiRE keep no episode sources).
    #[arg(long, value_enum)]
    pub to: Option<ToFormat>,
    /// Minari dataset id for --to minari (default: pbrl/NAME with NAME the output
    /// directory's name, which must then look like NAME-vN).
    #[arg(long)]
    pub dataset_id: Option<String>,
    /// Frames per second for --to lerobot (default: the rate the store records, as a store
    /// converted from LeRobot does; otherwise 30, with a note).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Environment id recorded in the manifest, e.g. metaworld:drawer-open-v3 or dmc:walker-walk.
    #[arg(long)]
    pub env: Option<String>,
    /// Source label for every episode (default: each input's file name; stores keep theirs).
    #[arg(long)]
    pub source: Option<String>,
    /// Episode length for inputs whose boundaries cannot be found otherwise.
    #[arg(long)]
    pub episode_len: Option<usize>,
    /// Rows per read block for HDF5 and npz inputs (bounds memory).
    #[arg(long, default_value_t = pbrl_ingest::DEFAULT_CHUNK_ROWS)]
    pub chunk_rows: usize,
    /// Transitions per Parquet row group (default 8192) / MCAP chunk (default 1024), closed at
    /// episode ends. An MCAP chunk is decompressed whole to read one of its episodes, hence
    /// its smaller default (random episodes as cheap as from Parquet).
    #[arg(long)]
    pub group_rows: Option<usize>,
    /// Compression of Parquet pages / MCAP chunks.
    #[arg(long, value_enum, default_value_t = CompressionArg::Zstd)]
    pub compression: CompressionArg,
    /// Keep NaN and infinite values instead of failing.
    #[arg(long)]
    pub allow_non_finite: bool,
    /// Overwrite OUTPUT if it exists.
    #[arg(long)]
    pub force: bool,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: ConvertArgs, quiet: bool) -> Result<()> {
    if args.chunk_rows == 0 || args.group_rows == Some(0) {
        bail!("--chunk-rows and --group-rows must be at least 1");
    }
    pbrl_store::check_output_path(&args.output, args.force)?;
    for input in &args.inputs {
        if input == &args.output {
            bail!("{}: input and output are the same path", input.display());
        }
    }
    if let Some(format) = args.to.and_then(ToFormat::export) {
        return export(&args, format, quiet);
    }
    if args.dataset_id.is_some() {
        bail!("--dataset-id is only for --to minari");
    }
    if args.fps.is_some() {
        bail!("--fps is only for --to lerobot");
    }
    let opts = IngestOptions {
        source_label: args.source.clone(),
        env: args.env.clone(),
        episode_len: args.episode_len,
        chunk_rows: Some(args.chunk_rows),
    };
    let map = match &args.map {
        Some(p) => Some(pbrl_ingest::robot::RobotMap::read(p)?),
        None => None,
    };
    let mut sources: Vec<(PathBuf, Box<dyn Source>)> = Vec::new();
    for input in &args.inputs {
        let src: Box<dyn Source> = match &map {
            Some(m) => Box::new(pbrl_ingest::robot::RobotLogSource::open(input, m, &opts).with_context(|| format!("failed to read '{}' with map '{}'", input.display(), args.map.as_ref().expect("map given").display()))?),
            None => open_source(input, args.from.map(Format::from), &opts).with_context(|| format!("failed to read '{}'", input.display()))?,
        };
        if let Some((first_path, first)) = sources.first() {
            if src.dims() != first.dims() {
                bail!(
                    "{}: obs/action dims {:?} differ from {:?} of '{}'",
                    input.display(),
                    src.dims(),
                    first.dims(),
                    first_path.display()
                );
            }
        }
        sources.push((input.clone(), src));
    }
    let (obs_dim, action_dim) = sources[0].1.dims();
    let env = args.env.clone().or_else(|| sources.iter().find_map(|(_, s)| s.env()));
    let kind = match args.to {
        Some(ToFormat::Parquet) => StoreKind::Parquet,
        Some(ToFormat::Mcap) => StoreKind::Mcap,
        Some(ToFormat::D4rlHdf5 | ToFormat::Minari | ToFormat::LirePickle | ToFormat::Lerobot) => unreachable!("exports return above"),
        None => StoreKind::for_output(&args.output),
    };
    let mut wopts = StoreWriterOptions::new(obs_dim, action_dim)
        .with_env(env)
        .with_allow_non_finite(args.allow_non_finite)
        .with_force(args.force)
        .with_compression(match args.compression {
            CompressionArg::Zstd => pbrl_store::Compression::Zstd,
            CompressionArg::None => pbrl_store::Compression::None,
        });
    if let Some(rows) = args.group_rows {
        wopts = wopts.with_group_target_rows(rows);
    }
    // One store converted into the other flavour keeps what its manifest records.
    if let [(_, only)] = sources.as_slice() {
        wopts.extra = only.manifest_extra();
    }
    // Simulator states travel when every input records them the same way; otherwise the
    // store has none (each input's states only mean something with its own layout).
    let first_state = sources[0].1.sim_state();
    let keep_states = first_state.is_some() && sources.iter().all(|(_, s)| s.sim_state() == first_state);
    wopts = wopts.with_sim_state(if keep_states { first_state } else { None });
    // and camera frames, when every input has them in one encoding
    let first_frames = sources[0].1.frames();
    let keep_frames = first_frames.is_some() && sources.iter().all(|(_, s)| s.frames().map(|f| f.encoding) == first_frames.as_ref().map(|f| f.encoding.clone()));
    wopts = wopts.with_frames(if keep_frames { first_frames } else { None });
    let mut writer = StoreWriter::create_kind(&args.output, kind, wopts)
        .with_context(|| format!("failed to create '{}'", args.output.display()))?;

    // Hash the inputs on another core while converting (a mapped input in place).
    let to_hash: Vec<(PathBuf, Option<std::sync::Arc<memmap2::Mmap>>)> = sources.iter().map(|(p, s)| (p.clone(), s.mapped_file())).collect();
    let hasher = std::thread::spawn(move || {
        to_hash
            .iter()
            .map(|(path, map)| match map {
                Some(map) => Ok(pbrl_ingest::sha256_hex(map)),
                None => pbrl_ingest::sha256_file(path),
            })
            .collect::<Vec<_>>()
    });

    let bar = transitions_bar(quiet || args.json, None);
    let mut infos: Vec<SourceInfo> = Vec::new();
    let mut upstream: Vec<SourceInfo> = Vec::new();
    for (path, src) in sources.iter_mut() {
        bar.set_message(path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
        let first_id = writer.episodes_written();
        let mut sink = |mut ep: pbrl_store::Episode| {
            bar.inc(ep.len() as u64);
            if !keep_states {
                ep.sim_state = None;
            }
            if !keep_frames {
                ep.frames = None;
            }
            writer.write_episode(&ep)
        };
        let info = src.stream(first_id, &mut sink).with_context(|| format!("failed to convert '{}'", path.display()))?;
        upstream.extend(src.upstream_sources());
        infos.push(info);
    }
    bar.finish_and_clear();
    let hashes = hasher.join().map_err(|_| anyhow::anyhow!("hashing thread panicked"))?;
    for (info, h) in infos.iter_mut().zip(hashes) {
        info.sha256 = h.with_context(|| format!("failed to hash '{}'", info.path))?;
    }
    // A store converted into the other flavour keeps the provenance it already had.
    let all_stores = sources.iter().all(|(_, s)| matches!(s.format(), Format::Mcap | Format::Parquet));
    writer.set_sources(if all_stores && !upstream.is_empty() { upstream } else { infos.clone() });
    let summary = writer.finish().with_context(|| format!("failed to finish '{}'", args.output.display()))?;
    drop(sources); // an HDF5 input's reader process ends here, and its peak is counted
    if args.json {
        let out = serde_json::json!({ "output": summary, "inputs": infos, "peak_rss_bytes": pbrl_cli::peak_rss_with_children_bytes() });
        outln!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        // One line per input, unless --quiet; notes (what was dropped or guessed) always.
        for i in &infos {
            if !quiet {
                pbrl_cli::errln!(
                    "{}: {} episodes, {} transitions ({}{})",
                    i.path,
                    i.episodes,
                    i.transitions,
                    i.format,
                    i.boundaries.as_ref().map(|b| format!(", boundaries: {b}")).unwrap_or_default()
                );
            }
            for n in &i.notes {
                if quiet {
                    pbrl_cli::errln!("{}: note: {n}", i.path);
                } else {
                    pbrl_cli::errln!("  note: {n}");
                }
            }
        }
        outln!(
            "wrote {} ({} store): {} episodes, {} transitions",
            summary.path.display(),
            match summary.kind { StoreKind::Parquet => "Parquet", StoreKind::Mcap => "MCAP" },
            summary.episodes,
            summary.transitions
        );
    }
    Ok(())
}

/// `convert STORE -o OUT --to d4rl-hdf5|minari|lire-pickle`.
fn export(args: &ConvertArgs, format: pbrl_export::ExportFormat, quiet: bool) -> Result<()> {
    let [input] = args.inputs.as_slice() else {
        bail!("--to {} exports one pbrl store; convert the {} inputs into one store first", format.name(), args.inputs.len());
    };
    let ignored = [("--env", args.env.is_some()), ("--source", args.source.is_some()), ("--episode-len", args.episode_len.is_some()), ("--group-rows", args.group_rows.is_some()), ("--allow-non-finite", args.allow_non_finite)];
    if let Some((flag, _)) = ignored.iter().find(|(_, given)| *given) {
        bail!("{flag} does not apply to --to {} (the export keeps the store's values)", format.name());
    }
    if args.dataset_id.is_some() && format != pbrl_export::ExportFormat::Minari {
        bail!("--dataset-id is only for --to minari");
    }
    if args.fps.is_some() && format != pbrl_export::ExportFormat::LeRobot {
        bail!("--fps is only for --to lerobot");
    }
    if matches!(args.from, Some(f) if !matches!(f, FromFormat::Mcap | FromFormat::Parquet)) {
        bail!("{}: --to {} exports a pbrl store; convert the input into a store first", input.display(), format.name());
    }
    let reader = pbrl_store::StoreReader::open(input).with_context(|| format!("failed to read '{}' (--to {} exports a pbrl store)", input.display(), format.name()))?;
    let bar = transitions_bar(quiet || args.json, None);
    bar.set_message(format!("export {}", format.name()));
    let opts = pbrl_export::ExportOptions { force: args.force, dataset_id: args.dataset_id.clone(), fps: args.fps };
    let mut progress = |done: u64, total: u64| {
        if bar.length() != Some(total) {
            bar.set_length(total);
        }
        bar.set_position(done);
    };
    let summary = pbrl_export::export(&reader, input, format, &args.output, &opts, &mut progress).with_context(|| format!("failed to export '{}'", input.display()))?;
    bar.finish_and_clear();
    if args.json {
        let out = serde_json::json!({ "output": summary, "input": input.display().to_string(), "peak_rss_bytes": pbrl_cli::peak_rss_bytes() });
        outln!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        for d in &summary.dropped {
            pbrl_cli::errln!("  note: not carried: {d}");
        }
        outln!("wrote {} ({}): {} episodes, {} transitions", summary.path, summary.format, summary.episodes, summary.transitions);
    }
    Ok(())
}
