//! The Parquet flavour: a directory with `manifest.json`, `episodes.parquet` and
//! `transitions/part-NNNNN.parquet`.
//!
//! Transitions are sorted by `(episode_id, step)`; an episode never straddles two part
//! files and row groups hold whole episodes, so reading one episode reads one row group's
//! column chunks. The writer fills one row group (about
//! [`StoreWriterOptions::group_target_rows`] transitions plus one episode) while worker
//! threads encode the previous ones (at most two per worker in flight); the reader decodes
//! one row group at a time.
use crate::atomic::TempOutput;
use crate::stats::ObsStats;
use crate::{
    Episode, EpisodeMeta, Error, Manifest, Result, StoreKind, StoreWriterOptions,
    WriteSummary, WriterInfo, FORMAT_NAME,
};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, RecordBatch,
    StringArray, UInt32Array, UInt64Array,
};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::file::metadata::PageIndexPolicy;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder, RowSelection, RowSelector,
};
use parquet::arrow::arrow_writer::{compute_leaves, ArrowColumnChunk, ArrowRowGroupWriterFactory};
use parquet::arrow::ArrowWriter;
use parquet::file::writer::SerializedFileWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use crate::object::{Blob, StoreRoot};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Name of the manifest file inside a Parquet store.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Name of the episode index file inside a Parquet store.
pub const EPISODES_FILE: &str = "episodes.parquet";
/// Folder of the transition part files.
pub const TRANSITIONS_DIR: &str = "transitions";
/// Rows per data page of the transitions files (a target: the writer checks it after each
/// write): small enough that reading one episode, through the offset index the reader
/// loads, decodes little beyond it (a random 500-step episode of a 1M-transition store: 1.0
/// ms against 5.7 ms with the default 1 MB pages), large enough that page headers and
/// compression stay cheap (the store grew by 1 %).
const PAGE_ROWS: usize = 512;

/// Arrow schema of `transitions/*.parquet` for the given widths.
pub fn transition_schema(obs_dim: usize, action_dim: usize) -> SchemaRef {
    transition_schema_with(obs_dim, action_dim, None, false)
}

/// Arrow schema of `transitions/*.parquet`, with the `sim_state` column (contract version 2)
/// and then the `frame` column (version 3, binary) when the store has them.
pub fn transition_schema_with(obs_dim: usize, action_dim: usize, sim_state_dim: Option<usize>, frames: bool) -> SchemaRef {
    let list = |n: usize| DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, false)), n as i32);
    let mut fields = vec![
        Field::new("episode_id", DataType::UInt64, false),
        Field::new("step", DataType::UInt32, false),
        Field::new("obs", list(obs_dim), false),
        Field::new("action", list(action_dim), false),
        Field::new("reward", DataType::Float32, false),
        Field::new("next_obs", list(obs_dim), false),
        Field::new("terminated", DataType::Boolean, false),
        Field::new("truncated", DataType::Boolean, false),
        Field::new("success", DataType::Boolean, true),
    ];
    if let Some(d) = sim_state_dim {
        fields.push(Field::new("sim_state", list(d), false));
    }
    if frames {
        fields.push(Field::new("frame", DataType::Binary, false));
    }
    Arc::new(Schema::new(fields))
}

/// Arrow schema of `episodes.parquet`.
pub fn episode_schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("episode_id", DataType::UInt64, false),
        Field::new("source", DataType::Utf8, false),
        Field::new("length", DataType::UInt32, false),
        Field::new("return", DataType::Float64, false),
        Field::new("success", DataType::Boolean, true),
        Field::new("terminated", DataType::Boolean, false),
        Field::new("truncated", DataType::Boolean, false),
        Field::new("file", DataType::Utf8, false),
        Field::new("row_group", DataType::UInt32, false),
        Field::new("file_row", DataType::UInt64, false),
        Field::new("first_row", DataType::UInt64, false),
    ]))
}

fn writer_properties(compression: crate::Compression) -> WriterProperties {
    // Float observations neither dictionary-encode nor benefit from page statistics;
    // both cost time on every row. episode_id and step keep chunk statistics so other
    // engines can prune row groups by episode.
    let comp = match compression {
        crate::Compression::Zstd => Compression::ZSTD(ZstdLevel::try_new(1).expect("zstd level 1")),
        crate::Compression::None => Compression::UNCOMPRESSED,
    };
    let mut b = WriterProperties::builder()
        .set_compression(comp)
        .set_dictionary_enabled(false)
        .set_statistics_enabled(EnabledStatistics::None)
        .set_max_row_group_row_count(None)
        .set_max_row_group_bytes(None)
        .set_data_page_row_count_limit(PAGE_ROWS)
        .set_write_batch_size(PAGE_ROWS)
        .set_created_by(format!("pbrl-store {}", env!("CARGO_PKG_VERSION")));
    for col in ["episode_id", "step"] {
        b = b.set_column_statistics_enabled(ColumnPath::from(col), EnabledStatistics::Chunk);
    }
    b.build()
}

/// Columns of one row group being assembled.
#[derive(Default)]
struct GroupBuffer {
    episode_id: Vec<u64>,
    step: Vec<u32>,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    success: Vec<Option<bool>>,
    sim_state: Vec<f32>,
    frames: Vec<Vec<u8>>,
}

impl GroupBuffer {
    fn rows(&self) -> usize {
        self.reward.len()
    }

    fn push(&mut self, ep: &Episode) {
        let n = ep.len();
        self.episode_id.extend(std::iter::repeat_n(ep.episode_id, n));
        self.step.extend(0..n as u32);
        self.obs.extend_from_slice(&ep.obs);
        self.action.extend_from_slice(&ep.action);
        self.reward.extend_from_slice(&ep.reward);
        self.next_obs.extend_from_slice(&ep.next_obs);
        self.terminated.extend_from_slice(&ep.terminated);
        self.truncated.extend_from_slice(&ep.truncated);
        match &ep.success {
            Some(s) => self.success.extend(s.iter().map(|&b| Some(b))),
            None => self.success.extend(std::iter::repeat_n(None, n)),
        }
        if let Some(s) = &ep.sim_state {
            self.sim_state.extend_from_slice(s);
        }
        if let Some(f) = &ep.frames {
            self.frames.extend(f.iter().cloned());
        }
    }

    fn take_batch(&mut self, schema: &SchemaRef, obs_dim: usize, action_dim: usize, sim_state_dim: Option<usize>, frames: bool) -> RecordBatch {
        let b = std::mem::take(self);
        let list = |values: Vec<f32>, n: usize| -> ArrayRef {
            let item = Arc::new(Field::new("item", DataType::Float32, false));
            Arc::new(FixedSizeListArray::new(item, n as i32, Arc::new(Float32Array::from(values)), None))
        };
        let mut columns: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(b.episode_id)),
            Arc::new(UInt32Array::from(b.step)),
            list(b.obs, obs_dim),
            list(b.action, action_dim),
            Arc::new(Float32Array::from(b.reward)),
            list(b.next_obs, obs_dim),
            Arc::new(BooleanArray::from(b.terminated)),
            Arc::new(BooleanArray::from(b.truncated)),
            Arc::new(BooleanArray::from(b.success)),
        ];
        if let Some(d) = sim_state_dim {
            columns.push(list(b.sim_state, d));
        }
        if frames {
            columns.push(Arc::new(arrow_array::BinaryArray::from_iter_values(b.frames.iter())));
        }
        RecordBatch::try_new(schema.clone(), columns).expect("columns match the transition schema")
    }
}

/// A row group's encoded column chunks, in schema order.
type EncodedChunks = parquet::errors::Result<Vec<ArrowColumnChunk>>;

/// One row group to encode: its submission number, its index in its part file and its rows.
struct GroupJob {
    seq: u64,
    row_group: usize,
    batch: RecordBatch,
}

fn encode_group(factory: &ArrowRowGroupWriterFactory, job: &GroupJob) -> EncodedChunks {
    let mut writers = factory.create_column_writers(job.row_group)?.into_iter();
    let schema = job.batch.schema();
    let mut chunks = Vec::with_capacity(schema.fields().len());
    for (field, column) in schema.fields().iter().zip(job.batch.columns()) {
        for leaf in compute_leaves(field, column)? {
            let mut w = writers.next().ok_or_else(|| parquet::errors::ParquetError::General("fewer column writers than leaves".into()))?;
            w.write(&leaf)?;
            chunks.push(w.close()?);
        }
    }
    Ok(chunks)
}

/// Encodes whole row groups on worker threads (one per core, at most 4) while the caller
/// reads the input and fills the next group; the chunks are handed back in submission order
/// for the caller to append. At most two groups per worker are in flight, so memory stays
/// bounded by the group size, not by the input.
struct GroupEncoder {
    jobs: Option<std::sync::mpsc::SyncSender<GroupJob>>,
    results: std::sync::mpsc::Receiver<(u64, EncodedChunks)>,
    threads: Vec<std::thread::JoinHandle<()>>,
    /// Results that came back before an earlier group's.
    early: std::collections::BTreeMap<u64, EncodedChunks>,
    submitted: u64,
    returned: u64,
}

fn encoder_lost() -> parquet::errors::ParquetError {
    parquet::errors::ParquetError::General("a column encoder thread stopped".into())
}

impl GroupEncoder {
    fn new(schema: &SchemaRef, props: &WriterProperties) -> parquet::errors::Result<Self> {
        // The factory only carries the schema plan and the properties (no per-file state
        // without encryption), so one made against a discarded sink serves every part file.
        let (_, factory) = ArrowWriter::try_new(std::io::sink(), schema.clone(), Some(props.clone()))?.into_serialized_writer()?;
        let factory = Arc::new(factory);
        let workers = std::thread::available_parallelism().map_or(2, |n| n.get()).clamp(1, 4);
        let (jobs, rx) = std::sync::mpsc::sync_channel::<GroupJob>(workers);
        let rx = Arc::new(std::sync::Mutex::new(rx));
        let (tx, results) = std::sync::mpsc::channel();
        let mut threads = Vec::with_capacity(workers);
        for k in 0..workers {
            let (rx, tx, factory) = (rx.clone(), tx.clone(), factory.clone());
            let thread = std::thread::Builder::new()
                .name(format!("pbrl-parquet-encoder-{k}"))
                .spawn(move || loop {
                    let job = match rx.lock() {
                        Ok(r) => r.recv(),
                        Err(_) => break,
                    };
                    let Ok(job) = job else { break };
                    // A panic must still answer its group, or the writer would wait forever.
                    let encoded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| encode_group(&factory, &job)))
                        .unwrap_or_else(|_| Err(parquet::errors::ParquetError::General("the column encoder panicked".into())));
                    if tx.send((job.seq, encoded)).is_err() {
                        break;
                    }
                })
                .map_err(|e| parquet::errors::ParquetError::General(format!("cannot start a column encoder thread: {e}")))?;
            threads.push(thread);
        }
        Ok(GroupEncoder { jobs: Some(jobs), results, threads, early: Default::default(), submitted: 0, returned: 0 })
    }

    /// Queues a row group (blocks while every worker is busy and the queue is full).
    fn submit(&mut self, row_group: usize, batch: RecordBatch) -> parquet::errors::Result<()> {
        let job = GroupJob { seq: self.submitted, row_group, batch };
        self.jobs.as_ref().ok_or_else(encoder_lost)?.send(job).map_err(|_| encoder_lost())?;
        self.submitted += 1;
        Ok(())
    }

    /// The next group's chunks in submission order: waits for them when `wait`, else only
    /// if they are already back. None when nothing is outstanding (or, without `wait`, ready).
    fn next(&mut self, wait: bool) -> Option<EncodedChunks> {
        if self.returned == self.submitted {
            return None;
        }
        loop {
            if let Some(r) = self.early.remove(&self.returned) {
                self.returned += 1;
                return Some(r);
            }
            let got = if wait {
                self.results.recv().map_err(|_| ())
            } else {
                match self.results.try_recv() {
                    Ok(r) => Ok(r),
                    Err(std::sync::mpsc::TryRecvError::Empty) => return None,
                    Err(std::sync::mpsc::TryRecvError::Disconnected) => Err(()),
                }
            };
            match got {
                Ok((seq, r)) => {
                    self.early.insert(seq, r);
                }
                Err(()) => {
                    self.returned += 1;
                    return Some(Err(encoder_lost()));
                }
            }
        }
    }
}

impl Drop for GroupEncoder {
    fn drop(&mut self) {
        self.jobs.take();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

struct PartWriter {
    writer: SerializedFileWriter<BufWriter<File>>,
    path: PathBuf,
    rows: u64,
}

/// Where the next row group goes: its part file, and the rows and groups before it there.
#[derive(Default)]
struct GroupPlace {
    part: usize,
    rows: u64,
    row_groups: u32,
}

struct IndexRow {
    meta: EpisodeMeta,
    file: String,
    row_group: u32,
    file_row: u64,
}

/// Streaming writer of a Parquet store directory.
pub struct ParquetStoreWriter {
    opts: StoreWriterOptions,
    out: TempOutput,
    schema: SchemaRef,
    props: WriterProperties,
    /// The part file being appended to.
    part: Option<PartWriter>,
    parts_closed: usize,
    /// The closed parts' `fsync`s, running.
    syncs: Vec<std::thread::JoinHandle<Result<()>>>,
    encoder: GroupEncoder,
    /// Rows of the groups submitted to the encoder and not yet appended, oldest first.
    in_flight: std::collections::VecDeque<u64>,
    /// Where the group being filled will go.
    place: GroupPlace,
    buf: GroupBuffer,
    index: Vec<IndexRow>,
    stats: ObsStats,
    transitions: u64,
}

impl ParquetStoreWriter {
    /// Starts a store at `path` (written under a temporary name until `finish`).
    pub fn try_new(path: &Path, opts: StoreWriterOptions) -> Result<Self> {
        let out = TempOutput::new(path, opts.force)?;
        std::fs::create_dir_all(out.path().join(TRANSITIONS_DIR)).map_err(|e| Error::io(out.path(), e))?;
        let schema = transition_schema_with(opts.obs_dim, opts.action_dim, opts.sim_state.as_ref().map(|s| s.dim), opts.frames.is_some());
        let props = writer_properties(opts.compression);
        let encoder = GroupEncoder::new(&schema, &props).map_err(|e| Error::parquet(out.path(), e))?;
        Ok(ParquetStoreWriter {
            schema,
            props,
            stats: ObsStats::new(opts.obs_dim),
            opts,
            out,
            part: None,
            parts_closed: 0,
            syncs: Vec::new(),
            encoder,
            in_flight: Default::default(),
            place: GroupPlace::default(),
            buf: GroupBuffer::default(),
            index: Vec::new(),
            transitions: 0,
        })
    }

    /// The options, for manifest fields known only at the end (the sources).
    pub(crate) fn options_mut(&mut self) -> &mut StoreWriterOptions {
        &mut self.opts
    }

    /// Encodes one episode, validated and in order ([`crate::StoreWriter`] checks both).
    pub(crate) fn encode_episode(&mut self, ep: &Episode) -> Result<()> {
        self.index.push(IndexRow {
            meta: ep.meta(self.transitions),
            file: part_name(self.place.part),
            row_group: self.place.row_groups,
            file_row: self.place.rows + self.buf.rows() as u64,
        });
        self.stats.add_rows(&ep.obs);
        self.transitions += ep.len() as u64;
        self.buf.push(ep);
        if self.buf.rows() >= self.opts.group_target_rows.unwrap_or(crate::DEFAULT_GROUP_TARGET_ROWS) {
            self.flush_group()?;
        }
        Ok(())
    }

    /// Hands the filled group to the encoder and appends whatever groups are already back.
    fn flush_group(&mut self) -> Result<()> {
        if self.buf.rows() == 0 {
            return Ok(());
        }
        let batch = self.buf.take_batch(&self.schema, self.opts.obs_dim, self.opts.action_dim, self.opts.sim_state.as_ref().map(|s| s.dim), self.opts.frames.is_some());
        let rows = batch.num_rows() as u64;
        self.encoder.submit(self.place.row_groups as usize, batch).map_err(|e| Error::parquet(self.out.path(), e))?;
        self.in_flight.push_back(rows);
        self.place.rows += rows;
        self.place.row_groups += 1;
        // The same rule as `append_encoded`'s, decided here so the index knows each
        // episode's file before its group is written.
        if self.place.rows >= self.opts.file_target_rows {
            self.place = GroupPlace { part: self.place.part + 1, ..Default::default() };
        }
        self.append_encoded(false)
    }

    /// Appends the encoded groups in order: those already back, or (`wait`) all of them.
    fn append_encoded(&mut self, wait: bool) -> Result<()> {
        while let Some(chunks) = self.encoder.next(wait) {
            let rows = self.in_flight.pop_front().expect("one row count per submitted group");
            if self.part.is_none() {
                let path = self.out.path().join(part_name(self.parts_closed));
                let file = File::create(&path).map_err(|e| Error::io(&path, e))?;
                // ArrowWriter embeds the Arrow schema in the footer; its serialized writer
                // then takes the row groups encoded elsewhere.
                let (writer, _) = ArrowWriter::try_new(BufWriter::with_capacity(1 << 20, file), self.schema.clone(), Some(self.props.clone()))
                    .and_then(|w| w.into_serialized_writer())
                    .map_err(|e| Error::parquet(&path, e))?;
                self.part = Some(PartWriter { writer, path, rows: 0 });
            }
            let part = self.part.as_mut().expect("part opened above");
            let appended = chunks.and_then(|chunks| {
                let mut rg = part.writer.next_row_group()?;
                for chunk in chunks {
                    chunk.append_to_row_group(&mut rg)?;
                }
                rg.close().map(|_| ())
            });
            appended.map_err(|e| Error::parquet(&part.path, e))?;
            part.rows += rows;
            if part.rows >= self.opts.file_target_rows {
                self.close_part()?;
            }
        }
        Ok(())
    }

    fn close_part(&mut self) -> Result<()> {
        if let Some(part) = self.part.take() {
            let path = part.path.clone();
            let inner = part.writer.into_inner().map_err(|e| Error::parquet(&path, e))?;
            let file = inner.into_inner().map_err(|e| Error::io(&path, e.into_error()))?;
            // A full part (about 300 MiB of float data) takes its own while to reach the
            // disk (0.3 s here): it is synced on a thread while the next part is encoded,
            // and `finish` waits for every sync before the store is renamed into place.
            let sync = std::thread::Builder::new()
                .name("pbrl-parquet-sync".into())
                .spawn(move || file.sync_all().map_err(|e| Error::io(&path, e)))
                .map_err(|e| Error::io(&part.path, e))?;
            self.syncs.push(sync);
            self.parts_closed += 1;
        }
        Ok(())
    }

    /// Waits until every closed part is on disk.
    fn wait_for_syncs(&mut self) -> Result<()> {
        for sync in self.syncs.drain(..) {
            sync.join().map_err(|_| Error::io(self.out.path(), std::io::Error::other("a part file's sync thread panicked")))??;
        }
        Ok(())
    }

    /// Writes the last row group, `episodes.parquet` and `manifest.json`, then renames the
    /// directory to its final name.
    pub(crate) fn finish(mut self) -> Result<WriteSummary> {
        self.flush_group()?;
        self.append_encoded(true)?;
        self.close_part()?;
        self.wait_for_syncs()?;
        let root = self.out.path().to_path_buf();
        write_episode_index(&root.join(EPISODES_FILE), &self.index)?;
        let (obs_mean, obs_std) = self.stats.mean_std();
        let manifest = Manifest {
            format: FORMAT_NAME.into(),
            version: Manifest::version_for(self.opts.sim_state.as_ref(), self.opts.frames.as_ref()),
            obs_dim: self.opts.obs_dim,
            action_dim: self.opts.action_dim,
            env: self.opts.env.clone(),
            episodes: self.index.len() as u64,
            transitions: self.transitions,
            obs_mean,
            obs_std,
            sources: self.opts.sources.clone(),
            writer: WriterInfo::default(),
            extra: self.opts.extra.clone(),
            sim_state: self.opts.sim_state.clone(),
            frames: self.opts.frames.clone(),
        };
        let mpath = root.join(MANIFEST_FILE);
        std::fs::write(&mpath, manifest.to_json()).map_err(|e| Error::io(&mpath, e))?;
        let episodes = self.index.len() as u64;
        let path = self.out.commit()?;
        Ok(WriteSummary { path, kind: StoreKind::Parquet, episodes, transitions: self.transitions })
    }
}

fn part_name(i: usize) -> String {
    format!("{TRANSITIONS_DIR}/part-{i:05}.parquet")
}

fn write_episode_index(path: &Path, rows: &[IndexRow]) -> Result<()> {
    let schema = episode_schema();
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.meta.episode_id))),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.meta.source.as_str()))),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.meta.length))),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.meta.episode_return))),
        Arc::new(BooleanArray::from(rows.iter().map(|r| r.meta.success).collect::<Vec<_>>())),
        Arc::new(BooleanArray::from(rows.iter().map(|r| r.meta.terminated).collect::<Vec<_>>())),
        Arc::new(BooleanArray::from(rows.iter().map(|r| r.meta.truncated).collect::<Vec<_>>())),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.file.as_str()))),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.row_group))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.file_row))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.meta.first_row))),
    ];
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(|e| Error::parquet(path, e))?;
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(1).expect("zstd level 1")))
        .build();
    let mut w = ArrowWriter::try_new(file, schema, Some(props)).map_err(|e| Error::parquet(path, e))?;
    w.write(&batch).map_err(|e| Error::parquet(path, e))?;
    w.close().map_err(|e| Error::parquet(path, e))?;
    Ok(())
}

struct Location {
    file: usize,
    row_group: usize,
    group_row: usize,
}

struct PartFile {
    path: PathBuf,
    /// In a bucket: the object, whose size is known (no request to open it again).
    object: Option<crate::object::ObjectFile>,
    meta: ArrowReaderMetadata,
}

impl PartFile {
    fn open(&self) -> Result<Blob> {
        match &self.object {
            Some(o) => Ok(Blob::Object(o.clone())),
            None => File::open(&self.path).map(Blob::Local).map_err(|e| Error::io(&self.path, e)),
        }
    }
}

/// The byte ranges that reading rows `first..first + rows` of row group `group` touches (to
/// fetch them from a bucket at once, not page by page as parquet asks for them): the
/// pages holding them in each column (from the offset index; a column without one: all of
/// its chunk), with any dictionary page before them.
fn episode_ranges(meta: &ArrowReaderMetadata, group: usize, first: usize, rows: usize) -> Vec<std::ops::Range<u64>> {
    let md = meta.metadata();
    let rg = md.row_group(group);
    let group_rows = rg.num_rows().max(0) as usize;
    let mut ranges = Vec::new();
    for (c, col) in rg.columns().iter().enumerate() {
        let (start, len) = col.byte_range();
        let Some(pages) = md.page_index().and_then(|p| p.offset_index(group, c)).map(|o| o.page_locations()) else {
            ranges.push(start..start + len);
            continue;
        };
        if let Some(p) = pages.first().filter(|p| p.offset as u64 > start) {
            ranges.push(start..p.offset as u64);
        }
        for (i, p) in pages.iter().enumerate() {
            let next = pages.get(i + 1).map_or(group_rows, |q| q.first_row_index.max(0) as usize);
            if (p.first_row_index.max(0) as usize) < first + rows && next > first {
                let o = p.offset.max(0) as u64;
                ranges.push(o..o + p.compressed_page_size.max(0) as u64);
            }
        }
    }
    ranges
}

/// Reader of a Parquet store directory, local or in a bucket (`s3://…`, see
/// [`crate::object`]). Opening reads the manifest, the episode index and each part file's
/// footer; episodes are decoded on demand.
pub struct ParquetStoreReader {
    root: PathBuf,
    manifest: Manifest,
    index: Vec<EpisodeMeta>,
    locations: Vec<Location>,
    files: Vec<PartFile>,
}

fn column<'a, T: 'static>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a T> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| Error::format(path, format!("column '{name}' is missing or has the wrong type")))
}

fn list_values<'a>(batch: &'a RecordBatch, name: &str, width: usize, path: &Path) -> Result<&'a [f32]> {
    let list: &FixedSizeListArray = column(batch, name, path)?;
    if list.value_length() as usize != width {
        return Err(Error::DimMismatch { what: format!("{}: column '{name}' width", path.display()), expected: width, found: list.value_length() as usize });
    }
    let values = list
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .ok_or_else(|| Error::format(path, format!("column '{name}' is not a list of float32")))?;
    let offset = list.offset() * width;
    Ok(&values.values()[offset..offset + list.len() * width])
}

impl ParquetStoreReader {
    /// Opens the store at `root`.
    pub fn try_new(root: &Path) -> Result<Self> {
        let src = StoreRoot::new(root)?;
        let mpath = src.display(MANIFEST_FILE);
        let manifest = Manifest::from_json(&mpath, &src.read_to_string(MANIFEST_FILE)?)?;
        let ipath = src.display(EPISODES_FILE);
        let file = src.open(EPISODES_FILE)?;
        let reader = ParquetRecordBatchReaderBuilder::try_new(file)
            .map_err(|e| Error::parquet(&ipath, e))?
            .build()
            .map_err(|e| Error::parquet(&ipath, e))?;
        let mut index = Vec::new();
        let mut raw_locations: Vec<(String, u32, u64)> = Vec::new();
        for batch in reader {
            let b = batch.map_err(|e| Error::parquet(&ipath, e))?;
            let id: &UInt64Array = column(&b, "episode_id", &ipath)?;
            let source: &StringArray = column(&b, "source", &ipath)?;
            let length: &UInt32Array = column(&b, "length", &ipath)?;
            let ret: &Float64Array = column(&b, "return", &ipath)?;
            let success: &BooleanArray = column(&b, "success", &ipath)?;
            let term: &BooleanArray = column(&b, "terminated", &ipath)?;
            let trunc: &BooleanArray = column(&b, "truncated", &ipath)?;
            let fname: &StringArray = column(&b, "file", &ipath)?;
            let rg: &UInt32Array = column(&b, "row_group", &ipath)?;
            let frow: &UInt64Array = column(&b, "file_row", &ipath)?;
            let first: &UInt64Array = column(&b, "first_row", &ipath)?;
            for i in 0..b.num_rows() {
                index.push(EpisodeMeta {
                    episode_id: id.value(i),
                    source: source.value(i).to_string(),
                    length: length.value(i),
                    episode_return: ret.value(i),
                    success: success.is_valid(i).then(|| success.value(i)),
                    terminated: term.value(i),
                    truncated: trunc.value(i),
                    first_row: first.value(i),
                });
                raw_locations.push((fname.value(i).to_string(), rg.value(i), frow.value(i)));
            }
        }
        if index.len() as u64 != manifest.episodes {
            return Err(Error::format(&ipath, format!("{} episodes in the index, the manifest says {}", index.len(), manifest.episodes)));
        }
        let total: u64 = index.iter().map(|m| m.length as u64).sum();
        if total != manifest.transitions {
            return Err(Error::format(&ipath, format!("episode lengths add up to {total}, the manifest says {} transitions", manifest.transitions)));
        }
        let mut files: Vec<PartFile> = Vec::new();
        let mut names: Vec<String> = Vec::new();
        let mut locations = Vec::with_capacity(index.len());
        for (pos, (name, rg, frow)) in raw_locations.into_iter().enumerate() {
            if names.last() != Some(&name) {
                if names.contains(&name) || name.contains("..") {
                    return Err(Error::format(&ipath, format!("episode index names part file '{name}' out of order")));
                }
                let path = src.display(&name);
                let f = src.open(&name)?;
                // With the offset index, reading one episode skips the pages before it in
                // its row group instead of decoding them (stores written before pages were
                // small have the index too, with big pages).
                let options = ArrowReaderOptions::new().with_offset_index_policy(PageIndexPolicy::Optional);
                let meta = ArrowReaderMetadata::load(&f, options).map_err(|e| Error::parquet(&path, e))?;
                let expected = transition_schema_with(manifest.obs_dim, manifest.action_dim, manifest.sim_state.as_ref().map(|s| s.dim), manifest.frames.is_some());
                if meta.schema().fields() != expected.fields() {
                    return Err(Error::format(&path, format!("schema does not match the manifest (obs_dim {}, action_dim {})", manifest.obs_dim, manifest.action_dim)));
                }
                let object = match &f {
                    Blob::Object(o) => Some(o.clone()),
                    Blob::Local(_) => None,
                };
                files.push(PartFile { path, object, meta });
                names.push(name);
            }
            let part = files.last().expect("pushed above");
            let groups = part.meta.metadata().row_groups();
            let rg = rg as usize;
            let Some(group) = groups.get(rg) else {
                return Err(Error::format(&part.path, format!("episode {} is in row group {rg}, the file has {}", index[pos].episode_id, groups.len())));
            };
            let group_first: u64 = groups[..rg].iter().map(|g| g.num_rows() as u64).sum();
            let len = index[pos].length as u64;
            if frow < group_first || frow + len > group_first + group.num_rows() as u64 {
                return Err(Error::format(&part.path, format!("episode {} does not lie inside row group {rg}", index[pos].episode_id)));
            }
            locations.push(Location { file: files.len() - 1, row_group: rg, group_row: (frow - group_first) as usize });
        }
        Ok(ParquetStoreReader { root: root.to_path_buf(), manifest, index, locations, files })
    }

    /// Store directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The episode index in store order.
    pub fn index(&self) -> &[EpisodeMeta] {
        &self.index
    }

    /// Reads the episode at `position` of the index: one row group, only its rows decoded
    /// into the episode.
    pub fn read_episode_at(&self, position: usize) -> Result<Episode> {
        let meta = self.index.get(position).ok_or(Error::NoSuchEpisode { episode_id: position as u64 })?;
        let ep = self.read_rows(position, 0, meta.length as usize)?;
        ep.check_length(meta, &self.files[self.locations[position].file].path)?;
        Ok(ep)
    }

    /// Steps `start..start + len` of the episode at `position` (checked by the caller to lie
    /// inside it), only their rows decoded (the pages they fall on read).
    pub fn read_steps_at(&self, position: usize, start: usize, len: usize) -> Result<Episode> {
        let ep = self.read_rows(position, start, len)?;
        if ep.len() != len {
            let meta = &self.index[position];
            return Err(Error::format(&self.files[self.locations[position].file].path, format!("episode {} has {} of steps {start}..{} (the index says {} steps)", meta.episode_id, ep.len(), start + len, meta.length)));
        }
        Ok(ep)
    }

    fn read_rows(&self, position: usize, start: usize, len: usize) -> Result<Episode> {
        let meta = self.index.get(position).ok_or(Error::NoSuchEpisode { episode_id: position as u64 })?;
        let loc = &self.locations[position];
        let part = &self.files[loc.file];
        let first = loc.group_row + start;
        let f = match part.open()? {
            Blob::Object(o) => Blob::Object(o.prefetched(&episode_ranges(&part.meta, loc.row_group, first, len))?),
            local => local,
        };
        let selection = RowSelection::from(vec![RowSelector::skip(first), RowSelector::select(len)]);
        let reader = ParquetRecordBatchReaderBuilder::new_with_metadata(f, part.meta.clone())
            .with_row_groups(vec![loc.row_group])
            .with_row_selection(selection)
            .with_batch_size(len.max(1))
            .build()
            .map_err(|e| Error::parquet(&part.path, e))?;
        let mut ep = Episode::for_meta(meta, self.manifest.obs_dim, self.manifest.action_dim);
        for batch in reader {
            let b = batch.map_err(|e| Error::parquet(&part.path, e))?;
            let n = b.num_rows();
            self.append_rows(&mut ep, &b, 0, n, start, &part.path)?;
        }
        Ok(ep)
    }

    /// Appends rows `[start, start+n)` of `b` to `ep`, checking ids and steps (`ep`'s first
    /// step is the episode's step `step0`).
    fn append_rows(&self, ep: &mut Episode, b: &RecordBatch, start: usize, n: usize, step0: usize, path: &Path) -> Result<()> {
        let (od, ad) = (self.manifest.obs_dim, self.manifest.action_dim);
        let ids: &UInt64Array = column(b, "episode_id", path)?;
        let steps: &UInt32Array = column(b, "step", path)?;
        let first_step = ep.len();
        for i in 0..n {
            if ids.value(start + i) != ep.episode_id || steps.value(start + i) as usize != step0 + first_step + i {
                return Err(Error::format(path, format!("rows of episode {} are out of place (found episode {} step {})", ep.episode_id, ids.value(start + i), steps.value(start + i))));
            }
        }
        let obs = list_values(b, "obs", od, path)?;
        let act = list_values(b, "action", ad, path)?;
        let next = list_values(b, "next_obs", od, path)?;
        let reward: &Float32Array = column(b, "reward", path)?;
        let term: &BooleanArray = column(b, "terminated", path)?;
        let trunc: &BooleanArray = column(b, "truncated", path)?;
        let success: &BooleanArray = column(b, "success", path)?;
        ep.obs.extend_from_slice(&obs[start * od..(start + n) * od]);
        ep.action.extend_from_slice(&act[start * ad..(start + n) * ad]);
        ep.next_obs.extend_from_slice(&next[start * od..(start + n) * od]);
        ep.reward.extend_from_slice(&reward.values()[start..start + n]);
        ep.terminated.extend((start..start + n).map(|i| term.value(i)));
        ep.truncated.extend((start..start + n).map(|i| trunc.value(i)));
        let has_success = (start..start + n).all(|i| success.is_valid(i));
        if has_success && (first_step == 0 || ep.success.is_some()) {
            ep.success.get_or_insert_with(Vec::new).extend((start..start + n).map(|i| success.value(i)));
        } else {
            ep.success = None;
        }
        if let Some(s) = &self.manifest.sim_state {
            let v = list_values(b, "sim_state", s.dim, path)?;
            ep.sim_state.get_or_insert_with(Vec::new).extend_from_slice(&v[start * s.dim..(start + n) * s.dim]);
        }
        if self.manifest.frames.is_some() {
            let f: &arrow_array::BinaryArray = column(b, "frame", path)?;
            ep.frames.get_or_insert_with(Vec::new).extend((start..start + n).map(|i| f.value(i).to_vec()));
        }
        Ok(())
    }

    /// Streams all episodes in store order, decoding one row group at a time.
    pub fn episodes(&self) -> Result<ParquetEpisodes<'_>> {
        Ok(ParquetEpisodes { reader: self, next: 0, group: None })
    }
}

/// Iterator over a Parquet store's episodes; see [`ParquetStoreReader::episodes`].
pub struct ParquetEpisodes<'a> {
    reader: &'a ParquetStoreReader,
    next: usize,
    group: Option<(usize, usize, Vec<RecordBatch>)>,
}

impl ParquetEpisodes<'_> {
    fn load_group(&mut self, file: usize, row_group: usize) -> Result<()> {
        let part = &self.reader.files[file];
        let rows = part.meta.metadata().row_group(row_group).num_rows().max(0) as usize;
        let f = match part.open()? {
            // With the offset index loaded, parquet reads page by page: one request per page.
            Blob::Object(o) => Blob::Object(o.prefetched(&episode_ranges(&part.meta, row_group, 0, rows))?),
            local => local,
        };
        let reader = ParquetRecordBatchReaderBuilder::new_with_metadata(f, part.meta.clone())
            .with_row_groups(vec![row_group])
            .with_batch_size(rows.max(1))
            .build()
            .map_err(|e| Error::parquet(&part.path, e))?;
        let batches = reader.collect::<std::result::Result<Vec<_>, _>>().map_err(|e| Error::parquet(&part.path, e))?;
        self.group = Some((file, row_group, batches));
        Ok(())
    }

    fn next_episode(&mut self) -> Result<Episode> {
        let pos = self.next;
        let r = self.reader;
        let loc = &r.locations[pos];
        let meta = &r.index[pos];
        if !matches!(&self.group, Some((f, g, _)) if *f == loc.file && *g == loc.row_group) {
            self.load_group(loc.file, loc.row_group)?;
        }
        let path = &r.files[loc.file].path;
        let (_, _, batches) = self.group.as_ref().expect("loaded above");
        let mut ep = Episode::for_meta(meta, r.manifest.obs_dim, r.manifest.action_dim);
        // Batches are whole row groups unless a reader split them; walk them by row offset.
        let mut batch_start = 0usize;
        let (mut want, end) = (loc.group_row, loc.group_row + meta.length as usize);
        for b in batches {
            let batch_end = batch_start + b.num_rows();
            if want < batch_end && want < end {
                let take = end.min(batch_end) - want;
                r.append_rows(&mut ep, b, want - batch_start, take, 0, path)?;
                want += take;
            }
            batch_start = batch_end;
        }
        ep.check_length(meta, path)?;
        Ok(ep)
    }
}

impl Iterator for ParquetEpisodes<'_> {
    type Item = Result<Episode>;
    fn next(&mut self) -> Option<Result<Episode>> {
        if self.next >= self.reader.index.len() {
            return None;
        }
        let r = self.next_episode();
        self.next = if r.is_ok() { self.next + 1 } else { usize::MAX };
        Some(r)
    }
}
