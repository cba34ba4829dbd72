//! LeRobot dataset directories, the layout of Hugging Face's `lerobot` (format v3.0, as
//! `lerobot` 0.4 writes it, and the earlier v2.1):
//!
//! - `meta/info.json`: `fps`, `codebase_version` and `features`, each `{dtype, shape, names}`;
//! - `data/chunk-NNN/file-NNN.parquet` (v3.0, many episodes per file) or
//!   `data/chunk-NNN/episode_NNNNNN.parquet` (v2.1): one row per frame, with
//!   `episode_index`, `frame_index` and a column per feature;
//! - `meta/tasks.parquet` (v3.0) or `meta/tasks.jsonl` (v2.1): the task strings.
//!
//! A frame is one step: its observation is the concatenation of every numeric
//! `observation.*` feature in `info.json` order (the manifest's `lerobot.obs_features` keeps
//! the layout, so `convert --to lerobot` splits it again), its action the `action` feature,
//! its reward `next.reward` (0 where the dataset has none), `next.done` on the last frame
//! a true terminal (otherwise the episode is cut, `truncated`), `next.success` the per-step
//! success where present. LeRobot keeps one state per frame and no state after the last
//! frame, so an episode of `T` frames gives `T` transitions with `next_obs[t] = obs[t + 1]`
//! and, for the last, `next_obs = obs`: nothing recorded is dropped, and an export back
//! gives every frame's state and action unchanged. The episode's source label is its task
//! (the first task of its first frame) unless `--source-label` says otherwise.
//!
//! The first `image` feature (PNG or JPEG bytes inside the frame rows) becomes the store's
//! per-step camera frames, which the labelling page shows as a segment's clip. Without one,
//! the first `video` feature does, decoded by `ffmpeg` ([`crate::video`]) into one JPEG per
//! frame: episode `e`'s frames are the video file's frames from `round(from_timestamp · fps)`
//! on, one per data frame (v3.0: the file and `from_timestamp` of `meta/episodes/`; v2.x: one
//! file per episode, from 0), the file named by `info.json`'s `video_path`. With no `ffmpeg`
//! the video is left out, and the notes say so. Other camera features are listed in the
//! manifest (`lerobot.camera_features`) but not carried.
//!
//! Streaming: the data files are read in order, a batch of rows at a time; memory is one
//! episode plus one batch.
use crate::{Error, Format, IngestOptions, Result, Sink, Source, SourceInfo};
use arrow_array::{Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array, Int64Array, LargeListArray, ListArray, RecordBatch, StringArray, LargeStringArray};
use arrow_schema::DataType;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;
use crate::video::VideoFrames;
use pbrl_store::Episode;
use std::path::{Path, PathBuf};

/// The `codebase_version`s whose layout is read.
pub const READ_VERSIONS: &[&str] = &["v2.0", "v2.1", "v3.0"];

/// Rows decoded per batch.
const BATCH_ROWS: usize = 8192;

/// Whether `path` is a LeRobot dataset directory (it has `meta/info.json`).
pub fn is_lerobot_dir(path: &Path) -> bool {
    path.join("meta").join("info.json").is_file()
}

/// One numeric feature of `info.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Feature {
    /// The feature's key (`observation.state`).
    pub name: String,
    /// Its dtype as `info.json` states it (`float32`, ...).
    pub dtype: String,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Its dimension names, where given (`info.json`'s `names`, kept as written).
    #[serde(default, skip_serializing_if = "serde_json::Value::is_null")]
    pub names: serde_json::Value,
}

impl Feature {
    /// Numbers per frame.
    pub fn width(&self) -> usize {
        self.shape.iter().product()
    }
}

/// The parts of `meta/info.json` a reader needs.
#[derive(Debug, Clone)]
pub struct Info {
    /// `codebase_version`.
    pub version: String,
    /// Frames per second.
    pub fps: f64,
    /// `robot_type`, where given.
    pub robot_type: Option<String>,
    /// The numeric `observation.*` features, in `info.json` order.
    pub obs: Vec<Feature>,
    /// The `action` feature.
    pub action: Feature,
    /// Whether `next.reward`, `next.done` and `next.success` are present.
    pub has_reward: bool,
    /// See `has_reward`.
    pub has_done: bool,
    /// See `has_reward`.
    pub has_success: bool,
    /// Image and video features.
    pub cameras: Vec<String>,
    /// The image feature carried as the store's frames (the first `image` feature).
    pub image: Option<String>,
    /// The first `video` feature, with its frame rate (`info.video.fps`, else `fps`).
    pub video: Option<(String, f64)>,
    /// `video_path`, the template of the video files' paths.
    pub video_path: Option<String>,
    /// `chunks_size`: episodes (v2.x) per chunk folder.
    pub chunks_size: u64,
    /// `total_frames`, where stated.
    pub total_frames: Option<u64>,
}

fn is_numeric(dtype: &str) -> bool {
    matches!(dtype, "float32" | "float64" | "float16" | "int64" | "int32" | "int16" | "int8" | "uint8" | "bool")
}

/// Reads and checks `meta/info.json` of the dataset at `root`.
pub fn read_info(root: &Path) -> Result<Info> {
    let path = root.join("meta").join("info.json");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::format(&path, format!("not JSON: {e}")))?;
    let version = v["codebase_version"].as_str().ok_or_else(|| Error::format(&path, "no 'codebase_version'"))?.to_string();
    if !READ_VERSIONS.contains(&version.as_str()) {
        return Err(Error::format(&path, format!("LeRobot codebase_version '{version}' is not read (read: {})", READ_VERSIONS.join(", "))));
    }
    let fps = v["fps"].as_f64().filter(|f| *f > 0.0).ok_or_else(|| Error::format(&path, "no positive 'fps'"))?;
    let features = v["features"].as_object().ok_or_else(|| Error::format(&path, "no 'features' object"))?;
    let mut obs = Vec::new();
    let mut action = None;
    let mut cameras = Vec::new();
    let mut image = None;
    let mut video = None;
    for (name, f) in features {
        let dtype = f["dtype"].as_str().ok_or_else(|| Error::format(&path, format!("feature '{name}' has no dtype")))?.to_string();
        if matches!(dtype.as_str(), "image" | "video") {
            if dtype == "image" && image.is_none() {
                image = Some(name.clone());
            }
            if dtype == "video" && video.is_none() {
                video = Some((name.clone(), f["info"]["video.fps"].as_f64().filter(|f| *f > 0.0).unwrap_or(fps)));
            }
            cameras.push(name.clone());
            continue;
        }
        let shape: Vec<usize> = f["shape"]
            .as_array()
            .and_then(|s| s.iter().map(|d| d.as_u64().map(|d| d as usize)).collect::<Option<Vec<_>>>())
            .ok_or_else(|| Error::format(&path, format!("feature '{name}' has no shape of whole numbers")))?;
        let feature = Feature { name: name.clone(), dtype: dtype.clone(), shape, names: f["names"].clone() };
        if name == "action" {
            if !is_numeric(&dtype) {
                return Err(Error::format(&path, format!("feature 'action' has dtype {dtype}, not a number type")));
            }
            action = Some(feature);
        } else if name.starts_with("observation.") && is_numeric(&dtype) {
            obs.push(feature);
        }
    }
    let names: Vec<&String> = features.keys().collect();
    let action = action.ok_or_else(|| Error::format(&path, format!("no 'action' feature (features: {})", crate::name_list(&names))))?;
    if obs.is_empty() {
        return Err(Error::format(&path, format!("no numeric 'observation.*' feature (features: {})", crate::name_list(&names))));
    }
    let has = |k: &str| features.contains_key(k);
    Ok(Info {
        version,
        fps,
        robot_type: v["robot_type"].as_str().map(str::to_string),
        obs,
        action,
        has_reward: has("next.reward"),
        has_done: has("next.done"),
        has_success: has("next.success"),
        cameras,
        image,
        video,
        video_path: v["video_path"].as_str().map(str::to_string),
        chunks_size: v["chunks_size"].as_u64().filter(|c| *c > 0).unwrap_or(1000),
        total_frames: v["total_frames"].as_u64(),
    })
}

/// The dataset's frame files in order (`data/*/*.parquet`, sorted by chunk then file).
pub fn data_files(root: &Path) -> Result<Vec<PathBuf>> {
    let data = root.join("data");
    let files = chunked_parquet_files(&data)?;
    if files.is_empty() {
        return Err(Error::format(&data, "no parquet files under data/*/"));
    }
    Ok(files)
}

/// `dir/*/*.parquet` (LeRobot's `chunk-NNN/file-NNN.parquet` layout), sorted.
fn chunked_parquet_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for chunk in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let chunk = chunk.map_err(|e| Error::io(dir, e))?.path();
        if !chunk.is_dir() {
            continue;
        }
        for f in std::fs::read_dir(&chunk).map_err(|e| Error::io(&chunk, e))? {
            let f = f.map_err(|e| Error::io(&chunk, e))?.path();
            if f.extension().is_some_and(|e| e == "parquet") {
                files.push(f);
            }
        }
    }
    files.sort();
    Ok(files)
}

/// The task strings by task index (`meta/tasks.parquet`, or v2.1's `meta/tasks.jsonl`).
pub fn read_tasks(root: &Path) -> Result<Vec<(i64, String)>> {
    let meta = root.join("meta");
    let jsonl = meta.join("tasks.jsonl");
    if jsonl.is_file() {
        let text = std::fs::read_to_string(&jsonl).map_err(|e| Error::io(&jsonl, e))?;
        let mut tasks = Vec::new();
        for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let v: serde_json::Value = serde_json::from_str(line).map_err(|e| Error::format(&jsonl, format!("line {}: {e}", i + 1)))?;
            match (v["task_index"].as_i64(), v["task"].as_str()) {
                (Some(k), Some(t)) => tasks.push((k, t.to_string())),
                _ => return Err(Error::format(&jsonl, format!("line {}: no task_index and task", i + 1))),
            }
        }
        return Ok(tasks);
    }
    let path = meta.join("tasks.parquet");
    if !path.is_file() {
        return Ok(Vec::new());
    }
    let file = std::fs::File::open(&path).map_err(|e| Error::io(&path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file).and_then(|b| b.build()).map_err(|e| Error::format(&path, e.to_string()))?;
    let mut tasks = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| Error::format(&path, e.to_string()))?;
        let index = batch.column_by_name("task_index").ok_or_else(|| Error::format(&path, "no 'task_index' column"))?;
        let index = ints(index, "task_index", &path)?;
        // pandas writes the frame's index (the task strings) as a column named after it
        let text = ["task", "__index_level_0__"]
            .iter()
            .find_map(|n| batch.column_by_name(n))
            .or_else(|| batch.columns().iter().find(|c| matches!(c.data_type(), DataType::Utf8 | DataType::LargeUtf8)))
            .ok_or_else(|| Error::format(&path, "no column of task strings"))?;
        for (i, k) in index.into_iter().enumerate() {
            tasks.push((k, string_at(text, i).unwrap_or_default()));
        }
    }
    Ok(tasks)
}

fn string_at(col: &ArrayRef, i: usize) -> Option<String> {
    if let Some(s) = col.as_any().downcast_ref::<StringArray>() {
        return (!s.is_null(i)).then(|| s.value(i).to_string());
    }
    col.as_any().downcast_ref::<LargeStringArray>().and_then(|s| (!s.is_null(i)).then(|| s.value(i).to_string()))
}

/// A column of whole numbers (`episode_index`, `frame_index`, `task_index`).
fn ints(col: &ArrayRef, name: &str, path: &Path) -> Result<Vec<i64>> {
    if col.null_count() > 0 {
        return Err(Error::format(path, format!("column '{name}' has null values")));
    }
    if let Some(a) = col.as_any().downcast_ref::<Int64Array>() {
        return Ok(a.values().to_vec());
    }
    if let Some(a) = col.as_any().downcast_ref::<Int32Array>() {
        return Ok(a.values().iter().map(|&v| v as i64).collect());
    }
    Err(Error::format(path, format!("column '{name}' is {}, not int64", col.data_type())))
}

/// Flat numbers of a primitive array, as f32 (each value's nearest f32; f32 columns exactly).
fn flat_numbers(values: &dyn Array, name: &str, path: &Path) -> Result<Vec<f32>> {
    if values.null_count() > 0 {
        return Err(Error::format(path, format!("column '{name}' has null values")));
    }
    let any = values.as_any();
    if let Some(a) = any.downcast_ref::<Float32Array>() {
        return Ok(a.values().to_vec());
    }
    if let Some(a) = any.downcast_ref::<Float64Array>() {
        return Ok(a.values().iter().map(|&v| v as f32).collect());
    }
    if let Some(a) = any.downcast_ref::<Int64Array>() {
        return Ok(a.values().iter().map(|&v| v as f32).collect());
    }
    if let Some(a) = any.downcast_ref::<Int32Array>() {
        return Ok(a.values().iter().map(|&v| v as f32).collect());
    }
    if let Some(a) = any.downcast_ref::<BooleanArray>() {
        return Ok((0..a.len()).map(|i| if a.value(i) { 1.0 } else { 0.0 }).collect());
    }
    let cast = arrow_cast::cast(values, &DataType::Float32).map_err(|_| Error::format(path, format!("column '{name}' holds {}, not numbers", values.data_type())))?;
    flat_numbers(cast.as_ref(), name, path)
}

/// `rows * width` numbers of a feature column: a list column (fixed or not) whose every row
/// holds `width` numbers, or, for `width == 1`, a column of scalars.
pub(crate) fn feature_rows(col: &ArrayRef, width: usize, name: &str, path: &Path) -> Result<Vec<f32>> {
    let rows = col.len();
    let (values, offsets): (ArrayRef, Option<Vec<usize>>) = match col.data_type() {
        DataType::FixedSizeList(_, n) => {
            let l = col.as_any().downcast_ref::<FixedSizeListArray>().expect("type checked");
            if *n as usize != width {
                return Err(Error::format(path, format!("column '{name}' holds {n} numbers per frame, info.json's shape says {width}")));
            }
            let start = l.offset() * width;
            (l.values().slice(start, rows * width), None)
        }
        DataType::List(_) => {
            let l = col.as_any().downcast_ref::<ListArray>().expect("type checked");
            (l.values().clone(), Some(l.value_offsets().iter().map(|&o| o as usize).collect()))
        }
        DataType::LargeList(_) => {
            let l = col.as_any().downcast_ref::<LargeListArray>().expect("type checked");
            (l.values().clone(), Some(l.value_offsets().iter().map(|&o| o as usize).collect()))
        }
        _ if width == 1 => return flat_numbers(col.as_ref(), name, path),
        other => return Err(Error::format(path, format!("column '{name}' is {other}, not a list of {width} numbers"))),
    };
    if col.null_count() > 0 {
        return Err(Error::format(path, format!("column '{name}' has null rows")));
    }
    match offsets {
        None => flat_numbers(values.as_ref(), name, path),
        Some(off) => {
            if let Some(r) = (0..rows).find(|&r| off[r + 1] - off[r] != width) {
                return Err(Error::format(path, format!("column '{name}' row {r} holds {} numbers, info.json's shape says {width}", off[r + 1] - off[r])));
            }
            let (a, b) = (off[0], off[rows]);
            flat_numbers(values.slice(a, b - a).as_ref(), name, path)
        }
    }
}

/// The encoded images of an `image` feature column (`struct<bytes, path>`, as `datasets`
/// stores an `Image`), one per row.
fn image_bytes(col: &ArrayRef, name: &str, path: &Path) -> Result<Vec<Vec<u8>>> {
    let s = col.as_any().downcast_ref::<arrow_array::StructArray>().ok_or_else(|| Error::format(path, format!("column '{name}' is {}, not an image struct<bytes, path>", col.data_type())))?;
    let b = s.column_by_name("bytes").ok_or_else(|| Error::format(path, format!("column '{name}' has no 'bytes' field (images stored by path are not read)")))?;
    let rows: Option<Vec<Vec<u8>>> = if let Some(a) = b.as_any().downcast_ref::<arrow_array::BinaryArray>() {
        (0..a.len()).map(|i| (s.is_valid(i) && a.is_valid(i)).then(|| a.value(i).to_vec())).collect()
    } else if let Some(a) = b.as_any().downcast_ref::<arrow_array::LargeBinaryArray>() {
        (0..a.len()).map(|i| (s.is_valid(i) && a.is_valid(i)).then(|| a.value(i).to_vec())).collect()
    } else {
        return Err(Error::format(path, format!("column '{name}' field 'bytes' is {}, not binary", b.data_type())));
    };
    rows.ok_or_else(|| Error::format(path, format!("column '{name}' has a frame without image bytes (images stored by path are not read)")))
}

/// Where the store's frames come from.
enum Camera {
    /// An `image` feature (its name, and its first frame's encoding, which every frame must
    /// share): the encoded bytes in the frame rows.
    Image(String, &'static str),
    /// A `video` feature, decoded by `ffmpeg`.
    Video(VideoCamera),
}

impl Camera {
    fn name(&self) -> &str {
        match self {
            Camera::Image(name, _) => name,
            Camera::Video(v) => &v.key,
        }
    }

    /// The encoding of the frames it gives.
    fn encoding(&self) -> &'static str {
        match self {
            Camera::Image(_, encoding) => encoding,
            Camera::Video(_) => "jpeg", // ffmpeg's mjpeg
        }
    }
}

/// A video feature's files and where each episode starts in them.
struct VideoCamera {
    key: String,
    fps: f64,
    ffmpeg: PathBuf,
    root: PathBuf,
    template: String,
    chunks_size: u64,
    /// v3.0: each episode's (chunk index, file index, from_timestamp) from `meta/episodes/`;
    /// v2.x: none (a file per episode, from its start).
    spans: Option<std::collections::HashMap<i64, (u64, u64, f64)>>,
    /// The file being decoded (episodes come in order, so a file is decoded once).
    reader: std::cell::RefCell<Option<VideoFrames>>,
}

impl VideoCamera {
    fn open(root: &Path, info: &Info, key: &str, fps: f64, ffmpeg: PathBuf) -> Result<VideoCamera> {
        let v3 = info.version == "v3.0";
        let template = info.video_path.clone().unwrap_or_else(|| {
            if v3 { "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4" } else { "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4" }.to_string()
        });
        let spans = if v3 { Some(read_video_spans(root, key)?) } else { None };
        Ok(VideoCamera { key: key.to_string(), fps, ffmpeg, root: root.to_path_buf(), template, chunks_size: info.chunks_size, spans, reader: std::cell::RefCell::new(None) })
    }

    /// The video file of episode `e` and the index of its first frame there.
    fn locate(&self, e: i64) -> Result<(PathBuf, u64)> {
        let (chunk, file, from) = match &self.spans {
            Some(spans) => *spans.get(&e).ok_or_else(|| Error::format(&self.root.join("meta").join("episodes"), format!("episode {e} has no row (its '{}' video is not located)", self.key)))?,
            None => (e as u64 / self.chunks_size, 0, 0.0),
        };
        let vars = [("chunk_index", chunk), ("file_index", file), ("episode_chunk", e as u64 / self.chunks_size), ("episode_index", e as u64)];
        Ok((self.root.join(fill_template(&self.template, &self.key, &vars)), (from * self.fps).round() as u64))
    }

    /// Episode `e`'s `n` frames as JPEGs.
    fn frames(&self, e: i64, n: usize) -> Result<Vec<Vec<u8>>> {
        let (path, start) = self.locate(e)?;
        let mut slot = self.reader.borrow_mut();
        if !slot.as_ref().is_some_and(|r| r.path() == path && r.position() <= start) {
            *slot = Some(VideoFrames::open(&self.ffmpeg, &path)?);
        }
        let reader = slot.as_mut().expect("opened");
        if !reader.skip_to(start)? {
            return Err(Error::format(&path, format!("the video has {} frames and ends before frame {start}, where episode {e} starts (from_timestamp × {} fps)", reader.position(), self.fps)));
        }
        let mut frames = Vec::with_capacity(n);
        while frames.len() < n {
            match reader.frame()? {
                Some(f) => frames.push(f),
                None => return Err(Error::format(&path, format!("the video ends after frame {}; episode {e} needs frames {start}..{} ({n} data frames)", start + frames.len() as u64, start + n as u64))),
            }
        }
        Ok(frames)
    }
}

/// `info.json`'s path templates (`{video_key}`, `{chunk_index:03d}`, ...), Python's format
/// syntax for the names and zero-padded widths they use.
fn fill_template(template: &str, key: &str, vars: &[(&str, u64)]) -> String {
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let Some(close) = rest[open..].find('}') else { break };
        let field = &rest[open + 1..open + close];
        let (name, spec) = field.split_once(':').unwrap_or((field, ""));
        let width: usize = spec.trim_start_matches('0').trim_end_matches('d').parse().unwrap_or(0);
        match (name, vars.iter().find(|(n, _)| *n == name)) {
            ("video_key", _) => out.push_str(key),
            (_, Some((_, v))) => out.push_str(&format!("{v:0width$}")),
            _ => out.push_str(&rest[open..=open + close]),
        }
        rest = &rest[open + close + 1..];
    }
    out.push_str(rest);
    out
}

/// Each episode's video span of feature `key` from `meta/episodes/*/*.parquet` (v3.0).
fn read_video_spans(root: &Path, key: &str) -> Result<std::collections::HashMap<i64, (u64, u64, f64)>> {
    let files = chunked_parquet_files(&root.join("meta").join("episodes"))?;
    let cols = ["episode_index".to_string(), format!("videos/{key}/chunk_index"), format!("videos/{key}/file_index"), format!("videos/{key}/from_timestamp")];
    let mut spans = std::collections::HashMap::new();
    for path in &files {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| Error::format(path, format!("not a readable parquet file: {e}")))?;
        let roots: Vec<String> = builder.schema().fields().iter().map(|f| f.name().clone()).collect();
        if let Some(missing) = cols.iter().find(|c| !roots.contains(c)) {
            return Err(Error::format(path, format!("no column '{missing}' (where episode videos are found)")));
        }
        let mask = ProjectionMask::roots(builder.parquet_schema(), cols.iter().map(|c| roots.iter().position(|r| r == c).expect("checked")));
        let reader = builder.with_projection(mask).build().map_err(|e| Error::format(path, e.to_string()))?;
        for batch in reader {
            let batch = batch.map_err(|e| Error::format(path, format!("cannot decode: {e}")))?;
            let col = |c: &str| batch.column_by_name(c).expect("projected");
            let (e, chunk, file) = (ints(col(&cols[0]), &cols[0], path)?, ints(col(&cols[1]), &cols[1], path)?, ints(col(&cols[2]), &cols[2], path)?);
            let from = seconds(col(&cols[3]), &cols[3], path)?;
            for i in 0..e.len() {
                if chunk[i] < 0 || file[i] < 0 || !(from[i] >= 0.0) {
                    return Err(Error::format(path, format!("episode {} has a negative or missing video chunk, file or from_timestamp", e[i])));
                }
                spans.insert(e[i], (chunk[i] as u64, file[i] as u64, from[i]));
            }
        }
    }
    Ok(spans)
}

/// A column of timestamps as f64 (float64, or float32 widened).
fn seconds(col: &ArrayRef, name: &str, path: &Path) -> Result<Vec<f64>> {
    if let Some(a) = col.as_any().downcast_ref::<Float64Array>() {
        return Ok((0..a.len()).map(|i| if a.is_null(i) { f64::NAN } else { a.value(i) }).collect());
    }
    if let Some(a) = col.as_any().downcast_ref::<Float32Array>() {
        return Ok((0..a.len()).map(|i| if a.is_null(i) { f64::NAN } else { a.value(i) as f64 }).collect());
    }
    Err(Error::format(path, format!("column '{name}' is {}, not float64", col.data_type())))
}

/// An opened LeRobot dataset directory.
pub struct LeRobotSource {
    root: PathBuf,
    info: Info,
    files: Vec<PathBuf>,
    tasks: Vec<(i64, String)>,
    label: Option<String>,
    default_label: String,
    /// The camera feature carried as the store's frames.
    camera: Option<Camera>,
    /// Why a video feature is not carried, where one is not.
    video_left_out: Option<String>,
}

impl LeRobotSource {
    /// Reads `meta/` and lists the data files.
    pub fn open(root: &Path, opts: &IngestOptions) -> Result<Self> {
        let info = read_info(root)?;
        let files = data_files(root)?;
        let tasks = read_tasks(root)?;
        let default_label = root.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "lerobot".into());
        let mut s = LeRobotSource { root: root.to_path_buf(), info, files, tasks, label: opts.source_label.clone(), default_label, camera: None, video_left_out: None };
        if let Some(name) = s.info.image.clone() {
            s.camera = Some(Camera::Image(name.clone(), s.first_frame_encoding(&name)?));
        } else if let Some((key, fps)) = s.info.video.clone() {
            match crate::video::find_ffmpeg().map_err(|e| Error::format(root, e))? {
                Some(ffmpeg) => {
                    s.camera = Some(Camera::Video(VideoCamera::open(root, &s.info, &key, fps, ffmpeg)?));
                }
                None => s.video_left_out = Some(format!("video feature '{key}' not carried: no ffmpeg on PATH (install ffmpeg, or name one with {})", crate::video::FFMPEG_ENV)),
            }
        }
        Ok(s)
    }

    /// The dataset's `info.json` as read.
    pub fn info(&self) -> &Info {
        &self.info
    }

    /// The encoding of the image feature's first frame (every frame must share it).
    fn first_frame_encoding(&self, name: &str) -> Result<&'static str> {
        let path = &self.files[0];
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| Error::format(path, format!("not a readable parquet file: {e}")))?;
        let Some(i) = builder.schema().fields().iter().position(|f| f.name() == name) else {
            return Err(Error::format(path, format!("no column '{name}' (info.json lists it)")));
        };
        let mask = ProjectionMask::roots(builder.parquet_schema(), [i]);
        let mut reader = builder.with_projection(mask).with_batch_size(1).build().map_err(|e| Error::format(path, e.to_string()))?;
        let batch = reader.next().ok_or_else(|| Error::format(path, "no frames"))?.map_err(|e| Error::format(path, format!("cannot decode: {e}")))?;
        let frames = image_bytes(batch.column(0), name, path)?;
        let first = frames.first().ok_or_else(|| Error::format(path, "no frames"))?;
        pbrl_store::frame_encoding(first).ok_or_else(|| Error::format(path, format!("'{name}' at the first frame is neither PNG nor JPEG")))
    }

    fn obs_dim(&self) -> usize {
        self.info.obs.iter().map(Feature::width).sum()
    }

    fn task_label(&self, task_index: Option<i64>) -> String {
        if let Some(l) = &self.label {
            return l.clone();
        }
        task_index
            .and_then(|k| self.tasks.iter().find(|(i, _)| *i == k))
            .map(|(_, t)| t.clone())
            .unwrap_or_else(|| self.default_label.clone())
    }
}

/// The frames of the episode being read.
#[derive(Default)]
struct EpisodeBuffer {
    episode_index: Option<i64>,
    next_frame: i64,
    task_index: Option<i64>,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    done: Vec<bool>,
    success: Vec<bool>,
    frames: Vec<Vec<u8>>,
}

impl Source for LeRobotSource {
    fn dims(&self) -> (usize, usize) {
        (self.obs_dim(), self.info.action.width())
    }

    fn format(&self) -> Format {
        Format::LeRobot
    }

    fn frames(&self) -> Option<pbrl_store::Frames> {
        let camera = self.camera.as_ref()?;
        Some(pbrl_store::Frames { encoding: camera.encoding().into(), source: camera.name().to_string() })
    }

    fn manifest_extra(&self) -> serde_json::Map<String, serde_json::Value> {
        let mut m = serde_json::Map::new();
        m.insert(
            "lerobot".into(),
            serde_json::json!({
                "codebase_version": self.info.version,
                "fps": self.info.fps,
                "robot_type": self.info.robot_type,
                "obs_features": self.info.obs,
                "action_feature": self.info.action,
                "camera_features": self.info.cameras,
            }),
        );
        m
    }

    fn stream(&mut self, first_episode_id: u64, sink: &mut Sink<'_>) -> Result<SourceInfo> {
        let (od, ad) = self.dims();
        let mut wanted: Vec<String> = self.info.obs.iter().map(|f| f.name.clone()).collect();
        wanted.extend(["action", "episode_index", "frame_index"].map(String::from));
        if let Some(Camera::Image(image, _)) = &self.camera {
            wanted.push(image.clone());
        }
        for (has, k) in [(self.info.has_reward, "next.reward"), (self.info.has_done, "next.done"), (self.info.has_success, "next.success"), (!self.tasks.is_empty(), "task_index")] {
            if has {
                wanted.push(k.into());
            }
        }
        let mut cur = EpisodeBuffer::default();
        let (mut next_id, mut transitions, mut last_episode) = (first_episode_id, 0u64, None::<(i64, PathBuf)>);
        // an episode read to its end, from `path`, goes to the sink in episode order
        let mut hand_on = |buffer: &mut EpisodeBuffer, path: &Path| -> Result<()> {
            let e = buffer.episode_index.expect("an episode with frames has an index");
            if let Some((prev, prev_path)) = &last_episode {
                if e <= *prev {
                    return Err(Error::format(path, format!("episode_index {e} comes after episode {prev} (in {}); frames must be stored in episode order", prev_path.display())));
                }
            }
            last_episode = Some((e, path.to_path_buf()));
            transitions += buffer.reward.len() as u64;
            let ep = self.episode(next_id, buffer, od, ad)?;
            next_id += 1;
            sink(ep).map_err(Error::from)
        };
        for path in &self.files {
            let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
            let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| Error::format(path, format!("not a readable parquet file: {e}")))?;
            let schema = builder.parquet_schema();
            let roots: Vec<String> = builder.schema().fields().iter().map(|f| f.name().clone()).collect();
            if let Some(missing) = wanted.iter().find(|w| !roots.contains(w)) {
                return Err(Error::format(path, format!("no column '{missing}' (info.json lists it; columns: {})", crate::name_list(&roots))));
            }
            let indices: Vec<usize> = wanted.iter().map(|w| roots.iter().position(|r| r == w).expect("checked")).collect();
            let mask = ProjectionMask::roots(schema, indices);
            let reader = builder.with_projection(mask).with_batch_size(BATCH_ROWS).build().map_err(|e| Error::format(path, e.to_string()))?;
            for batch in reader {
                let batch = batch.map_err(|e| Error::format(path, format!("cannot decode: {e}")))?;
                self.take_batch(&batch, path, &mut cur, &mut |buffer| hand_on(buffer, path))?;
            }
        }
        if cur.episode_index.is_some() {
            hand_on(&mut cur, self.files.last().expect("at least one data file"))?;
        }
        let mut notes = Vec::new();
        if !self.info.has_reward {
            notes.push("no next.reward feature: reward 0".into());
        }
        let carried = self.camera.as_ref().map(Camera::name);
        let unread_video = self.video_left_out.as_ref().and(self.info.video.as_ref()).map(|(k, _)| k.as_str());
        let left: Vec<&String> = self.info.cameras.iter().filter(|c| Some(c.as_str()) != carried && Some(c.as_str()) != unread_video).collect();
        if !left.is_empty() {
            notes.push(format!("camera features not carried: {}", crate::name_list(&left)));
        }
        notes.extend(self.video_left_out.clone());
        match &self.camera {
            Some(Camera::Image(image, _)) => notes.push(format!("'{image}' kept as the store's frames")),
            Some(Camera::Video(v)) => notes.push(format!("'{}' decoded by {} into the store's JPEG frames", v.key, v.ffmpeg.display())),
            None => {}
        }
        if let Some(total) = self.info.total_frames {
            if total != transitions {
                return Err(Error::format(&self.root.join("meta").join("info.json"), format!("total_frames is {total}, the data files hold {transitions} frames")));
            }
        }
        Ok(SourceInfo {
            path: self.root.display().to_string(),
            sha256: String::new(),
            format: Format::LeRobot.name().into(),
            boundaries: Some("episode_index".into()),
            episodes: next_id - first_episode_id,
            transitions,
            notes,
        })
    }
}

impl LeRobotSource {
    /// Appends a batch's frames to `cur`, handing every episode that ends inside it to `done`.
    fn take_batch(&self, batch: &RecordBatch, path: &Path, cur: &mut EpisodeBuffer, done: &mut dyn FnMut(&mut EpisodeBuffer) -> Result<()>) -> Result<()> {
        let n = batch.num_rows();
        let col = |name: &str| batch.column_by_name(name).expect("projected");
        let obs: Vec<Vec<f32>> = self.info.obs.iter().map(|f| feature_rows(col(&f.name), f.width(), &f.name, path)).collect::<Result<_>>()?;
        let action = feature_rows(col("action"), self.info.action.width(), "action", path)?;
        let episode = ints(col("episode_index"), "episode_index", path)?;
        let frame = ints(col("frame_index"), "frame_index", path)?;
        let reward = if self.info.has_reward { Some(feature_rows(col("next.reward"), 1, "next.reward", path)?) } else { None };
        let flags = |name: &str| -> Result<Vec<bool>> { Ok(feature_rows(col(name), 1, name, path)?.into_iter().map(|v| v != 0.0).collect()) };
        let done_flags = if self.info.has_done { Some(flags("next.done")?) } else { None };
        let success = if self.info.has_success { Some(flags("next.success")?) } else { None };
        let task = if self.tasks.is_empty() { None } else { Some(ints(col("task_index"), "task_index", path)?) };
        let mut images = match &self.camera {
            Some(Camera::Image(name, enc)) => {
                let images = image_bytes(col(name), name, path)?;
                if let Some(i) = images.iter().position(|b| pbrl_store::frame_encoding(b) != Some(enc)) {
                    return Err(Error::format(path, format!("'{name}' at episode {} frame {} is not {enc} like the first frame (a store keeps frames in one encoding)", episode[i], frame[i])));
                }
                Some(images)
            }
            _ => None,
        };
        if let Some(r) = &reward {
            if let Some(i) = r.iter().position(|v| !v.is_finite()) {
                return Err(Error::format(path, format!("next.reward is {} at episode {} frame {}", r[i], episode[i], frame[i])));
            }
        }
        for (f, values) in self.info.obs.iter().zip(&obs) {
            let w = f.width();
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(Error::format(path, format!("{} is {} at episode {} frame {}", f.name, values[i], episode[i / w], frame[i / w])));
            }
        }
        let aw = self.info.action.width();
        if let Some(i) = action.iter().position(|v| !v.is_finite()) {
            return Err(Error::format(path, format!("action is {} at episode {} frame {}", action[i], episode[i / aw], frame[i / aw])));
        }
        for r in 0..n {
            if cur.episode_index != Some(episode[r]) {
                if cur.episode_index.is_some() {
                    done(cur)?;
                }
                *cur = EpisodeBuffer { episode_index: Some(episode[r]), task_index: task.as_ref().map(|t| t[r]), ..EpisodeBuffer::default() };
            }
            if frame[r] != cur.next_frame {
                return Err(Error::format(path, format!("episode {} jumps from frame {} to frame {} (frames must be stored in order, from 0)", episode[r], cur.next_frame - 1, frame[r])));
            }
            cur.next_frame += 1;
            if let Some(d) = &done_flags {
                if cur.done.last() == Some(&true) {
                    return Err(Error::format(path, format!("episode {} has next.done set at frame {}, before its last frame", episode[r], frame[r] - 1)));
                }
                cur.done.push(d[r]);
            }
            for (f, values) in self.info.obs.iter().zip(&obs) {
                let w = f.width();
                cur.obs.extend_from_slice(&values[r * w..(r + 1) * w]);
            }
            cur.action.extend_from_slice(&action[r * aw..(r + 1) * aw]);
            cur.reward.push(reward.as_ref().map_or(0.0, |v| v[r]));
            if let Some(s) = &success {
                cur.success.push(s[r]);
            }
            if let Some(im) = images.as_mut() {
                cur.frames.push(std::mem::take(&mut im[r]));
            }
        }
        Ok(())
    }

    fn episode(&self, id: u64, f: &mut EpisodeBuffer, od: usize, ad: usize) -> Result<Episode> {
        let t = f.reward.len();
        let terminated = f.done.last().copied().unwrap_or(false);
        let mut ep = Episode::new(id, self.task_label(f.task_index), od, ad);
        ep.obs = std::mem::take(&mut f.obs);
        ep.action = std::mem::take(&mut f.action);
        ep.reward = std::mem::take(&mut f.reward);
        let mut next = Vec::with_capacity(t * od);
        next.extend_from_slice(&ep.obs[od.min(ep.obs.len())..]);
        next.extend_from_slice(&ep.obs[(t - 1) * od..]);
        ep.next_obs = next;
        let (term, trunc) = crate::end_flags(t, terminated, !terminated);
        ep.terminated = term;
        ep.truncated = trunc;
        if self.info.has_success {
            ep.success = Some(std::mem::take(&mut f.success));
        }
        match &self.camera {
            Some(Camera::Image(..)) => ep.frames = Some(std::mem::take(&mut f.frames)),
            Some(Camera::Video(v)) => ep.frames = Some(v.frames(f.episode_index.expect("an episode with frames has an index"), t)?),
            None => {}
        }
        *f = EpisodeBuffer::default();
        Ok(ep)
    }
}
