//! HDF5 inputs: D4RL files and Minari dataset directories.
//!
//! **D4RL**: root datasets `observations (N, obs_dim)`, `actions (N, action_dim)`,
//! `rewards (N,)`, `terminals (N,)`, `timeouts (N,)` and optionally
//! `next_observations`, and `infos/success (N,)` per-step success flags (as the Meta-World
//! D4RL-style files and `pbrl-data convert --to d4rl-hdf5` write them). An episode ends at a
//! step with `terminals` or `timeouts` set;
//! rows after the last flag form a final episode cut by the end of the log. Without
//! `next_observations`, `next_obs[t] = obs[t+1]` inside an episode, and the last step
//! is handled as `d4rl.qlearning_dataset` does: after a timeout (or the end of the log)
//! the next observation is unknown, so that step is dropped; after a true terminal it is
//! kept (its reward matters) with `next_obs = obs` — never used, since V(s') = 0 there.
//! Rows are read in blocks of [`IngestOptions::chunk_rows`], so memory is one block plus
//! one episode.
//!
//! **Minari**: a dataset directory with `data/metadata.json` (minari 0.5; `metadata.json`
//! at the top is accepted too) and `data/main_data.hdf5`, holding groups
//! `episode_{id}` with `observations (T+1, obs_dim)`, `actions (T, action_dim)`,
//! `rewards`, `terminations`, `truncations (T,)` and optionally `infos/success`
//! (T or T+1 entries; with T+1 the reset entry is dropped). One episode is read at a time.
//! The extras `pbrl-data convert --to minari` writes are read back: each group's `source`
//! attribute (unless `--source` is given) and the metadata's `pbrl_env`.
use crate::{end_flags, Error, Format, IngestOptions, Result, Sink, Source, SourceInfo};
use pbrl_store::Episode;
use std::path::{Path, PathBuf};

fn h5err(path: &Path, what: &str, e: hdf5::Error) -> Error {
    Error::format(path, format!("{what}: {e}"))
}

fn open_file(path: &Path) -> Result<hdf5::File> {
    // HDF5 prints its own error stack to stderr; silence it, errors come back as values.
    hdf5::silence_errors(true);
    hdf5::File::open(path).map_err(|e| Error::format(path, format!("not a readable HDF5 file (truncated or corrupt?): {e}")))
}

/// Shape of a dataset as (rows, width).
fn rows_width(path: &Path, name: &str, ds: &hdf5::Dataset) -> Result<(usize, usize)> {
    let shape = ds.shape();
    match shape.as_slice() {
        [n] => Ok((*n, 1)),
        [n, w] => Ok((*n, *w)),
        other => Err(Error::format(path, format!("'{name}' has shape {other:?}, expected 1 or 2 dimensions"))),
    }
}

/// Rows `[a, b)` of a 1- or 2-D numeric dataset as flat f32 (float32 bit for bit).
fn read_f32(path: &Path, name: &str, ds: &hdf5::Dataset, a: usize, b: usize) -> Result<Vec<f32>> {
    let r = if ds.ndim() == 1 {
        ds.read_slice_1d::<f32, _>(ndarray::s![a..b]).map(|x| x.into_raw_vec_and_offset().0)
    } else {
        ds.read_slice_2d::<f32, _>(ndarray::s![a..b, ..]).map(|x| x.as_standard_layout().iter().copied().collect())
    };
    r.map_err(|e| h5err(path, &format!("cannot read rows {a}..{b} of '{name}'"), e))
}

/// Rows `[a, b)` of a flag dataset (h5py's bool enum, integer or float), nonzero as true.
///
/// Never read into Rust `bool`s: a corrupt byte in the enum (neither FALSE = 0 nor TRUE = 1)
/// comes out of HDF5's conversion as a byte that is not a valid `bool` either, which is
/// undefined behaviour (a mutated D4RL file once gave polars a flag column 16 rows short of
/// the others). The enum is read as its integer values instead (integer and float datasets
/// as f32), and any nonzero value is a set flag.
fn read_flags(path: &Path, name: &str, ds: &hdf5::Dataset, a: usize, b: usize) -> Result<Vec<bool>> {
    use hdf5::types::TypeDescriptor;
    let is_enum = ds.dtype().and_then(|t| t.to_descriptor()).is_ok_and(|t| matches!(t, TypeDescriptor::Boolean | TypeDescriptor::Enum(_)));
    if is_enum && ds.ndim() == 1 {
        let v = ds.read_slice_1d::<i8, _>(ndarray::s![a..b]).map_err(|e| h5err(path, &format!("cannot read rows {a}..{b} of '{name}'"), e))?;
        return Ok(v.iter().map(|&x| x != 0).collect());
    }
    Ok(read_f32(path, name, ds, a, b)?.into_iter().map(|v| v != 0.0).collect())
}

fn dataset(path: &Path, group: &hdf5::Group, name: &str, where_: &str) -> Result<hdf5::Dataset> {
    if !group.link_exists(name) {
        let present = crate::name_list(&group.member_names().unwrap_or_default());
        return Err(Error::format(path, format!("missing dataset '{where_}{name}' (present: {present})")));
    }
    group.dataset(name).map_err(|e| h5err(path, &format!("'{where_}{name}' is not a dataset"), e))
}

/// An opened D4RL HDF5 file.
pub struct D4rlSource {
    path: PathBuf,
    file: hdf5::File,
    rows: usize,
    dims: (usize, usize),
    has_next_obs: bool,
    has_timeouts: bool,
    has_success: bool,
    chunk_rows: usize,
    label: String,
}

impl D4rlSource {
    /// Opens the file and checks the datasets' shapes.
    pub fn open(path: &Path, opts: &IngestOptions) -> Result<Self> {
        let file = open_file(path)?;
        let mut lens = Vec::new();
        let (n, od) = rows_width(path, "observations", &dataset(path, &file, "observations", "")?)?;
        let (na, ad) = rows_width(path, "actions", &dataset(path, &file, "actions", "")?)?;
        lens.push(("actions", na));
        for name in ["rewards", "terminals"] {
            let (r, w) = rows_width(path, name, &dataset(path, &file, name, "")?)?;
            if w != 1 {
                return Err(Error::format(path, format!("'{name}' has width {w}, expected ({n},)")));
            }
            lens.push((name, r));
        }
        let has_timeouts = file.link_exists("timeouts");
        if has_timeouts {
            lens.push(("timeouts", rows_width(path, "timeouts", &dataset(path, &file, "timeouts", "")?)?.0));
        }
        let has_next_obs = file.link_exists("next_observations");
        if has_next_obs {
            let (r, w) = rows_width(path, "next_observations", &dataset(path, &file, "next_observations", "")?)?;
            if w != od {
                return Err(Error::format(path, format!("'next_observations' has width {w}, 'observations' {od}")));
            }
            lens.push(("next_observations", r));
        }
        let has_success = file.group("infos").map(|g| g.link_exists("success")).unwrap_or(false);
        if has_success {
            let infos = file.group("infos").map_err(|e| h5err(path, "'infos' is not a group", e))?;
            let (r, w) = rows_width(path, "infos/success", &dataset(path, &infos, "success", "infos/")?)?;
            if w != 1 {
                return Err(Error::format(path, format!("'infos/success' has width {w}, expected ({n},)")));
            }
            lens.push(("infos/success", r));
        }
        for (name, r) in lens {
            if r != n {
                return Err(Error::format(path, format!("datasets of mismatched length: observations has {n} rows, {name} has {r}")));
            }
        }
        if n == 0 {
            return Err(Error::format(path, "the dataset is empty"));
        }
        Ok(D4rlSource { path: path.to_path_buf(), file, rows: n, dims: (od, ad), has_next_obs, has_timeouts, has_success, chunk_rows: opts.chunk_rows(), label: opts.label_for(path) })
    }
}

impl Source for D4rlSource {
    fn dims(&self) -> (usize, usize) {
        self.dims
    }

    fn format(&self) -> Format {
        Format::D4rlHdf5
    }

    fn stream(&mut self, first_episode_id: u64, sink: &mut Sink<'_>) -> Result<SourceInfo> {
        let path = self.path.clone();
        let p = &path;
        let (od, ad) = self.dims;
        let obs_ds = dataset(p, &self.file, "observations", "")?;
        let act_ds = dataset(p, &self.file, "actions", "")?;
        let rew_ds = dataset(p, &self.file, "rewards", "")?;
        let term_ds = dataset(p, &self.file, "terminals", "")?;
        let time_ds = if self.has_timeouts { Some(dataset(p, &self.file, "timeouts", "")?) } else { None };
        let next_ds = if self.has_next_obs { Some(dataset(p, &self.file, "next_observations", "")?) } else { None };
        let success_ds = if self.has_success { Some(dataset(p, &self.file.group("infos").map_err(|e| h5err(p, "'infos' is not a group", e))?, "success", "infos/")?) } else { None };
        let n = self.rows;
        let mut next_id = first_episode_id;
        let mut transitions = 0u64;
        let (mut dropped_steps, mut empty) = (0usize, 0usize);
        let mut ep = Episode::new(next_id, self.label.clone(), od, ad);
        let mut a = 0usize;
        while a < n {
            let b = (a + self.chunk_rows).min(n);
            // One row of look-ahead for next_obs when the file has no next_observations.
            let b_obs = if next_ds.is_none() { (b + 1).min(n) } else { b };
            let obs = read_f32(p, "observations", &obs_ds, a, b_obs)?;
            let act = read_f32(p, "actions", &act_ds, a, b)?;
            let rew = read_f32(p, "rewards", &rew_ds, a, b)?;
            let term = read_flags(p, "terminals", &term_ds, a, b)?;
            let time = match &time_ds {
                Some(ds) => read_flags(p, "timeouts", ds, a, b)?,
                None => vec![false; b - a],
            };
            let next = match &next_ds {
                Some(ds) => Some(read_f32(p, "next_observations", ds, a, b)?),
                None => None,
            };
            let success = match &success_ds {
                Some(ds) => Some(read_flags(p, "infos/success", ds, a, b)?),
                None => None,
            };
            for i in 0..b - a {
                let row = a + i;
                let terminal = term[i];
                let end = terminal || time[i] || row == n - 1;
                let o = &obs[i * od..(i + 1) * od];
                let next_obs: Option<&[f32]> = match &next {
                    Some(nx) => Some(&nx[i * od..(i + 1) * od]),
                    None if !end => Some(&obs[(i + 1) * od..(i + 2) * od]),
                    None if terminal => Some(o),
                    None => None,
                };
                match next_obs {
                    Some(no) => ep.push_step(o, &act[i * ad..(i + 1) * ad], rew[i], no, false, false, success.as_ref().map(|s| s[i])),
                    None => dropped_steps += 1,
                }
                if end {
                    let len = ep.len();
                    if len == 0 {
                        empty += 1;
                    } else {
                        (ep.terminated, ep.truncated) = end_flags(len, terminal, !terminal);
                        transitions += len as u64;
                        next_id += 1;
                    }
                    let done = std::mem::replace(&mut ep, Episode::new(next_id, self.label.clone(), od, ad));
                    if !done.is_empty() {
                        sink(done)?;
                    }
                }
            }
            a = b;
        }
        let mut notes = Vec::new();
        if dropped_steps > 0 {
            notes.push(format!("{dropped_steps} final steps of time-limited episodes dropped (no next_observations to complete them)"));
        }
        if empty > 0 {
            notes.push(format!("{empty} episodes left with no steps skipped"));
        }
        if !self.has_timeouts {
            notes.push("no 'timeouts' dataset: episodes end only at terminals and at the end of the log".into());
        }
        Ok(SourceInfo {
            path: path.display().to_string(),
            sha256: String::new(),
            format: Format::D4rlHdf5.name().into(),
            boundaries: Some(if self.has_timeouts { "terminals-or-timeouts" } else { "terminals" }.into()),
            episodes: next_id - first_episode_id,
            transitions,
            notes,
        })
    }
}

/// An opened Minari dataset directory.
pub struct MinariSource {
    path: PathBuf,
    file: hdf5::File,
    episodes: Vec<(u64, String)>,
    dims: (usize, usize),
    env: Option<String>,
    label: String,
    /// `--source`, which wins over the groups' `source` attributes.
    label_given: bool,
}

impl MinariSource {
    /// Reads `metadata.json`, lists the episode groups and checks the first one's shapes.
    pub fn open(dir: &Path, opts: &IngestOptions) -> Result<Self> {
        // minari 0.5 writes <dataset>/data/metadata.json; older layouts keep it at the top.
        let meta_path = [dir.join("data").join("metadata.json"), dir.join("metadata.json")]
            .into_iter()
            .find(|p| p.is_file())
            .unwrap_or_else(|| dir.join("data").join("metadata.json"));
        let text = std::fs::read_to_string(&meta_path).map_err(|e| Error::io(&meta_path, e))?;
        let meta: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::format(&meta_path, format!("invalid JSON: {e}")))?;
        let pbrl_env = meta.get("pbrl_env").and_then(|e| e.as_str()).map(str::to_string);
        let env = meta
            .get("env_spec")
            .and_then(|s| match s {
                serde_json::Value::String(t) => serde_json::from_str::<serde_json::Value>(t).ok(),
                other => Some(other.clone()),
            })
            .and_then(|s| s.get("id").and_then(|i| i.as_str()).map(|i| format!("gymnasium:{i}")))
            .or(pbrl_env);
        let path = dir.join("data").join("main_data.hdf5");
        let file = open_file(&path)?;
        let mut episodes: Vec<(u64, String)> = file
            .member_names()
            .map_err(|e| h5err(&path, "cannot list episodes", e))?
            .into_iter()
            .filter_map(|name| name.strip_prefix("episode_").and_then(|id| id.parse().ok()).map(|id| (id, name)))
            .collect();
        episodes.sort();
        let Some((_, first)) = episodes.first() else {
            return Err(Error::format(&path, "no episode_{id} groups"));
        };
        let g = file.group(first).map_err(|e| h5err(&path, &format!("'{first}' is not a group"), e))?;
        if g.link_exists("observations") && g.group("observations").is_ok() {
            return Err(Error::format(&path, format!("{first}/observations is a dict observation space; only flat Box observations are supported")));
        }
        let (_, od) = rows_width(&path, "observations", &dataset(&path, &g, "observations", &format!("{first}/"))?)?;
        let (_, ad) = rows_width(&path, "actions", &dataset(&path, &g, "actions", &format!("{first}/"))?)?;
        Ok(MinariSource { path, file, episodes, dims: (od, ad), env, label: opts.label_for(dir), label_given: opts.source_label.is_some() })
    }

    fn read_episode(&self, name: &str, id: u64) -> Result<Episode> {
        let p = &self.path;
        let g = self.file.group(name).map_err(|e| h5err(p, &format!("'{name}' is not a group"), e))?;
        let w = format!("{name}/");
        let obs_ds = dataset(p, &g, "observations", &w)?;
        let act_ds = dataset(p, &g, "actions", &w)?;
        let (no, od) = rows_width(p, "observations", &obs_ds)?;
        let (t, ad) = rows_width(p, "actions", &act_ds)?;
        if (od, ad) != self.dims {
            return Err(Error::format(p, format!("{name}: obs/action widths {od}/{ad} differ from the first episode's {}/{}", self.dims.0, self.dims.1)));
        }
        if no != t + 1 {
            return Err(Error::format(p, format!("{name}: observations has {no} rows, expected actions + 1 = {}", t + 1)));
        }
        let obs = read_f32(p, &format!("{w}observations"), &obs_ds, 0, no)?;
        let source = match g.attr("source") {
            Ok(a) if !self.label_given => a.read_scalar::<hdf5::types::VarLenUnicode>().map(|s| s.as_str().to_string()).map_err(|e| h5err(p, &format!("{name}: 'source' attribute is not a string"), e))?,
            _ => self.label.clone(),
        };
        let mut ep = Episode::new(id, source, od, ad);
        ep.obs = obs[..t * od].to_vec();
        ep.next_obs = obs[od..].to_vec();
        ep.action = read_f32(p, &format!("{w}actions"), &act_ds, 0, t)?;
        let mut flags = Vec::new();
        for key in ["rewards", "terminations", "truncations"] {
            let ds = dataset(p, &g, key, &w)?;
            let (r, _) = rows_width(p, key, &ds)?;
            if r != t {
                return Err(Error::format(p, format!("{name}: '{key}' has {r} rows, expected {t}")));
            }
            if key == "rewards" {
                ep.reward = read_f32(p, &format!("{w}{key}"), &ds, 0, t)?;
            } else {
                flags.push(read_flags(p, &format!("{w}{key}"), &ds, 0, t)?);
            }
        }
        let terminated = flags[0].last().copied().unwrap_or(false);
        let truncated = !terminated;
        (ep.terminated, ep.truncated) = end_flags(t, terminated, truncated);
        if let Ok(infos) = g.group("infos") {
            if infos.link_exists("success") {
                let ds = dataset(p, &infos, "success", &format!("{w}infos/"))?;
                let (r, _) = rows_width(p, "success", &ds)?;
                let all = read_flags(p, &format!("{w}infos/success"), &ds, 0, r)?;
                ep.success = match r {
                    r if r == t => Some(all),
                    r if r == t + 1 => Some(all[1..].to_vec()),
                    _ => return Err(Error::format(p, format!("{name}: infos/success has {r} rows, expected {t} or {}", t + 1))),
                };
            }
        }
        Ok(ep)
    }
}

impl Source for MinariSource {
    fn dims(&self) -> (usize, usize) {
        self.dims
    }

    fn env(&self) -> Option<String> {
        self.env.clone()
    }

    fn format(&self) -> Format {
        Format::Minari
    }

    fn stream(&mut self, first_episode_id: u64, sink: &mut Sink<'_>) -> Result<SourceInfo> {
        let mut transitions = 0u64;
        let mut written = 0u64;
        let mut empty = 0usize;
        for (_, name) in &self.episodes {
            let ep = self.read_episode(name, first_episode_id + written)?;
            if ep.is_empty() {
                empty += 1;
                continue;
            }
            transitions += ep.len() as u64;
            written += 1;
            sink(ep)?;
        }
        let mut notes = Vec::new();
        if empty > 0 {
            notes.push(format!("{empty} episodes with no steps skipped"));
        }
        Ok(SourceInfo {
            path: self.path.parent().and_then(|d| d.parent()).unwrap_or(&self.path).display().to_string(),
            sha256: String::new(),
            format: Format::Minari.name().into(),
            boundaries: Some("episode-groups".into()),
            episodes: written,
            transitions,
            notes,
        })
    }
}
