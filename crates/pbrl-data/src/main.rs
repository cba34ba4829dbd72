//! `pbrl-data`: convert, inspect, collect, mix and sample offline preference-RL datasets.
//!
//! Thin on purpose: flags are parsed here and handed to the library crates; only this
//! binary prints, shows progress and maps errors to exit codes (0 ok, 1 error, 2 usage).

#[macro_use]
extern crate pbrl_cli; // outln!, in every module

mod collect;
mod convert;
mod export_labels;
mod filter;
mod inspect;
mod label;
mod mix;
mod pairs;
mod progress;
mod query;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Offline preference-based RL data tooling: convert the field's logs (LiRE pickles, IPL npz,
/// D4RL and Minari HDF5, ROS 2 / Foxglove MCAP recordings by a topic map) into pbrl trajectory
/// stores (Parquet or MCAP) and back out, inspect, query and filter them, collect Meta-World
/// datasets, mix expert and random data, sample labelled segment pairs, and let people label
/// pairs in the browser.
#[derive(Parser)]
#[command(name = "pbrl-data", version, about, long_about = None, propagate_version = true, after_help = "Stores and preference sets may be in a bucket wherever a path is taken: s3://BUCKET/PATH (gs://, az://, http(s):// read-only), configured from the environment as the AWS tools are (AWS_ENDPOINT_URL, AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_REGION). The upstream formats (pickles, npz, HDF5) are read from local paths.")]
struct Cli {
    /// Print less (no progress bars).
    #[arg(short, long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Convert LiRE pickles, IPL npz logs, D4RL/Minari HDF5 or pbrl stores into one store,
    /// or export a store to D4RL HDF5, Minari or a LiRE pickle (--to).
    ///
    /// OUT ending in .mcap is written as an MCAP store, anything else as a Parquet store
    /// directory. Several INPUTs (for example LiRE's three seed files) go into one store,
    /// with episode ids continuing across them. The output appears only when complete.
    Convert(convert::ConvertArgs),
    /// Summarise a store (or any convertible input): episodes, lengths, returns, success,
    /// sources and the episode-boundary semantics found.
    Inspect(inspect::InspectArgs),
    /// Sample pairs of length-L segments from a store and label them with a scripted
    /// teacher (or take labels from a file), writing a preference set (Parquet).
    Pairs(pairs::PairsArgs),
    /// Collect a dataset in the real simulator (Meta-World) with a recipe of scripted
    /// experts, random and eps-greedy policies.
    Collect(collect::CollectArgs),
    /// Mix expert and random trajectories in an exact ratio into a new store.
    Mix(mix::MixArgs),
    /// Ask a store or preference set a question in SQL (polars): tables episodes,
    /// transitions, pairs. See --help for the columns and examples.
    Query(query::QueryArgs),
    /// Keep the episodes of a store for which an SQL predicate over `episodes` holds, as a
    /// new store (statistics recomputed). See --help for examples.
    Filter(filter::FilterArgs),
    /// Label pairs in the browser: a local page shows two segments side by side, the keys
    /// answer, every answer goes durably into a journal (resumable, several annotators).
    Label(label::LabelArgs),
    /// Write a preference set in the field's label formats: a Preference Transformer / DPPO
    /// human_label folder, or an IPL feedback .npz (docs/label-formats.md).
    ExportLabels(export_labels::ExportLabelsArgs),
}

fn main() -> ExitCode {
    // a reader child of an HDF5 input serves it and ends here; the parent reads those in one
    if let Some(code) = pbrl_ingest::hdf5_process::serve_reader_or_isolate() {
        return code;
    }
    let cli = match pbrl_cli::start::<Cli>("pbrl-data") {
        Ok(c) => c,
        Err(code) => return code,
    };
    let result = match cli.command {
        Command::Convert(args) => convert::run(args, cli.quiet),
        Command::Inspect(args) => inspect::run(args, cli.quiet),
        Command::Pairs(args) => pairs::run(args, cli.quiet),
        Command::Collect(args) => collect::run(args, cli.quiet),
        Command::Mix(args) => mix::run(args, cli.quiet),
        Command::Query(args) => query::run(args, cli.quiet),
        Command::Filter(args) => filter::run(args, cli.quiet),
        Command::Label(args) => label::run(args, cli.quiet),
        Command::ExportLabels(args) => export_labels::run(args, cli.quiet),
    };
    pbrl_cli::finish("pbrl-data", result)
}
