use anyhow::{bail, Context, Result};
use clap::Args;
use pbrl_label::server::{self, Session, SessionOptions};
use pbrl_store::StoreReader;
use std::path::PathBuf;

/// Flags of `pbrl-data label`.
#[derive(Args)]
#[command(after_help = "\
A person labels pairs in the browser: two segments side by side, playing in step; \
keys ← / → (the left / right one is better), = (equally good), space (skip), backspace (undo). \
Every answer is appended to the journal (-o) and on disk before the next pair shows, so a \
stopped server loses nothing it acknowledged; the same command resumes where the journal \
stops. Several annotators can label the same candidates into one journal (one server each, \
--annotator tells them apart). Gold pairs (--gold, or repeats of earlier pairs with the sides \
swapped) are mixed in unmarked at --gold-rate.

Then:
  pbrl-data inspect JOURNAL                       agreement with gold, Cohen's kappa, time per label
  pbrl-data pairs STORE --labels JOURNAL --annotator NAME -o prefs.parquet
  pbrl train reward STORE --prefs prefs.parquet -o reward

Example:
  pbrl-data pairs drawer.parquet -n 300 --seed 7 -o candidates.parquet
  pbrl-data label drawer.parquet --pairs candidates.parquet -o labels.jsonl --annotator ana")]
pub struct LabelArgs {
    /// The store the candidate pairs were drawn from.
    pub store: PathBuf,
    /// Candidate pairs: a preference set of STORE (from `pbrl-data pairs`; its teacher's
    /// labels are never shown, and are kept in the journal for the agreement report).
    #[arg(long = "pairs")]
    pub candidates: PathBuf,
    /// The journal (JSON lines): started if missing, resumed if it exists.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Who is labelling (recorded with every answer).
    #[arg(long)]
    pub annotator: String,
    /// Gold pairs: an oracle-labelled preference set of STORE (e.g. `pbrl-data pairs -n 50
    /// --teacher oracle --seed 99`). Without it, gold items repeat earlier pairs, sides swapped.
    #[arg(long)]
    pub gold: Option<PathBuf>,
    /// Chance of a gold item after each candidate (0 for none).
    #[arg(long, default_value_t = 0.1)]
    pub gold_rate: f64,
    /// Seed of where gold items go (with the annotator's name).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Address to listen on. Anything but a loopback address requires the printed token on
    /// every request.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// Port (0: any free one; the address is printed).
    #[arg(long, default_value_t = 8000)]
    pub port: u16,
    /// Clip frame size WIDTHxHEIGHT, for stores that record simulator states (rendered
    /// offscreen by MuJoCo).
    #[arg(long, default_value = "256x192", value_parser = parse_size)]
    pub clip_size: (u32, u32),
    /// Camera of the clips (default: the environment's own view, Meta-World's "corner").
    #[arg(long, default_value = "")]
    pub camera: String,
    /// Rendering threads, one simulator each.
    #[arg(long, default_value_t = 2)]
    pub render_threads: usize,
    /// Never render clips: plot the observations even when the store has simulator states.
    #[arg(long)]
    pub no_clips: bool,
    /// Print the address as one JSON line on stdout when ready.
    #[arg(long)]
    pub json: bool,
}

fn parse_size(s: &str) -> std::result::Result<(u32, u32), String> {
    let (w, h) = s.split_once('x').ok_or_else(|| format!("'{s}' is not WIDTHxHEIGHT"))?;
    let (w, h) = (w.parse::<u32>().map_err(|_| format!("bad width in '{s}'"))?, h.parse::<u32>().map_err(|_| format!("bad height in '{s}'"))?);
    if !(16..=1920).contains(&w) || !(16..=1920).contains(&h) {
        return Err(format!("'{s}': width and height must be 16 to 1920"));
    }
    Ok((w, h))
}

pub fn run(args: LabelArgs, _quiet: bool) -> Result<()> {
    if !args.gold_rate.is_finite() {
        bail!("--gold-rate must be a number in [0, 1)");
    }
    let shown = args.store.display().to_string();
    let reader = StoreReader::open(&args.store).with_context(|| format!("failed to open store '{shown}'"))?;
    let opts = SessionOptions {
        store_shown: &shown,
        candidates: &args.candidates,
        gold: args.gold.as_deref(),
        gold_rate: args.gold_rate,
        seed: args.seed,
        journal: &args.output,
        annotator: &args.annotator,
        clips: (!args.no_clips).then(|| pbrl_label::clips::ClipOptions { width: args.clip_size.0, height: args.clip_size.1, camera: args.camera.clone(), workers: args.render_threads.clamp(1, 8) }),
    };
    // the address first: a port in use fails before the journal is touched
    let listener = server::bind(&args.host, args.port)?;
    let session = Session::open(reader, &opts)?;
    let token = if server::is_loopback(&args.host) { None } else { Some(server::new_token()?) };
    let addr = listener.local_addr().context("listening socket has no address")?;
    let url = match &token {
        Some(t) => format!("http://{addr}/?token={t}"),
        None => format!("http://{addr}/"),
    };
    if args.json {
        outln!("{}", serde_json::json!({ "url": url, "port": addr.port(), "annotator": args.annotator, "position": session.position(), "total": session.total(), "journal": args.output.display().to_string(), "clips": session.renders_clips() }));
    } else {
        outln!("labelling as {}: {} of {} items answered; open {url}", args.annotator, session.position(), session.total());
        if session.clips_are_recorded() {
            outln!("segments are shown from the store's recorded camera frames (scaled to {}x{})", args.clip_size.0, args.clip_size.1);
        } else if session.renders_clips() {
            outln!("segments are rendered from the store's simulator states ({}x{}, {} threads)", args.clip_size.0, args.clip_size.1, args.render_threads.clamp(1, 8));
        }
        outln!("journal: {} (Ctrl-C stops; run the same command to go on)", args.output.display());
    }
    server::serve(listener, session, token)?;
    Ok(())
}
