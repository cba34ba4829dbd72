//! The MCAP flavour: one `.mcap` file, zstd chunks holding whole episodes, message and
//! chunk indexes, a summary section.
//!
//! * `/pbrl/transition`: one `pbrl.v1.Transition` per step, `log_time` = the step's row in
//!   the whole store (a synthetic monotone clock, in ns), so an episode is a log-time range.
//! * `/pbrl/episode`: one `pbrl.v1.Episode` per episode, `log_time` = its last row. They are
//!   kept until the end and written together in their own trailing chunk, so opening a
//!   store reads the summary and that chunk only, not the transitions.
//! * Metadata record `pbrl.dataset`, key `manifest`: the manifest JSON.
//!
//! The writer encodes one chunk (about [`StoreWriterOptions::group_target_rows`]
//! transitions) while a second thread compresses and writes the previous ones (at most
//! two waiting), and keeps the episode summaries; the reader holds one decompressed chunk.
//! MCAP files written by other tools with these schemas are read too: without a
//! `pbrl.dataset` record or `/pbrl/episode` messages, the index and manifest are rebuilt
//! by one pass over the transitions.
use crate::atomic::TempOutput;
use crate::object::Blob;
use crate::proto;
use crate::stats::ObsStats;
use crate::{
    Episode, EpisodeMeta, Error, Manifest, Result, StoreKind, StoreWriterOptions,
    WriteSummary, WriterInfo, FORMAT_NAME, FORMAT_VERSION,
};
use ::mcap::records::{MessageHeader, Metadata, MetadataIndex};
use ::mcap::sans_io::indexed_reader::{IndexedReadEvent, IndexedReader, IndexedReaderOptions, ReadOrder};
use ::mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader};
use ::mcap::{Summary, WriteOptions, Writer};
use prost::Message as _;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Read, SeekFrom};
use std::sync::Arc;
use std::path::{Path, PathBuf};

/// Topic of the per-step messages.
pub const TRANSITION_TOPIC: &str = "/pbrl/transition";
/// Topic of the per-episode messages.
pub const EPISODE_TOPIC: &str = "/pbrl/episode";
/// Name of the metadata record holding the manifest.
pub const DATASET_METADATA: &str = "pbrl.dataset";
/// Schema name of [`proto::Transition`].
pub const TRANSITION_SCHEMA: &str = "pbrl.v1.Transition";
/// Schema name of [`proto::Episode`].
pub const EPISODE_SCHEMA: &str = "pbrl.v1.Episode";

/// One chunk's transition messages, protobuf-encoded: each header with the end of its
/// message in `bytes`.
#[derive(Default)]
struct EncodedChunk {
    messages: Vec<(MessageHeader, usize)>,
    bytes: Vec<u8>,
}

type McapFileWriter = Writer<BufWriter<File>>;

/// The MCAP writer on its own thread: it compresses and writes the chunks that the caller
/// encodes, so encoding (and reading the input) overlaps compression. At most two chunks
/// wait for it.
struct ChunkSink {
    chunks: Option<std::sync::mpsc::SyncSender<EncodedChunk>>,
    thread: Option<std::thread::JoinHandle<::mcap::McapResult<McapFileWriter>>>,
}

impl ChunkSink {
    fn new(mut writer: McapFileWriter) -> std::io::Result<Self> {
        let (chunks, rx) = std::sync::mpsc::sync_channel::<EncodedChunk>(2);
        let thread = std::thread::Builder::new().name("pbrl-mcap-writer".into()).spawn(move || {
            for chunk in rx {
                let mut start = 0;
                for (header, end) in &chunk.messages {
                    writer.write_to_known_channel(header, &chunk.bytes[start..*end])?;
                    start = *end;
                }
                // Chunks are closed by hand at episode ends.
                writer.flush()?;
            }
            Ok(writer)
        })?;
        Ok(ChunkSink { chunks: Some(chunks), thread: Some(thread) })
    }

    /// Hands a chunk over; false if the writer thread stopped (its error comes from `finish`).
    fn send(&mut self, chunk: EncodedChunk) -> bool {
        self.chunks.as_ref().is_some_and(|c| c.send(chunk).is_ok())
    }

    /// Waits for every chunk to be written and returns the writer.
    fn finish(mut self) -> ::mcap::McapResult<McapFileWriter> {
        self.chunks.take();
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            _ => Err(::mcap::McapError::Io(std::io::Error::other("the MCAP writer thread stopped"))),
        }
    }
}

impl Drop for ChunkSink {
    fn drop(&mut self) {
        self.chunks.take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Streaming writer of an MCAP store.
pub struct McapStoreWriter {
    opts: StoreWriterOptions,
    out: TempOutput,
    sink: Option<ChunkSink>,
    transition_channel: u16,
    episode_channel: u16,
    episodes: Vec<proto::Episode>,
    stats: ObsStats,
    transitions: u64,
    chunk: EncodedChunk,
    chunk_rows: usize,
    sequence: u32,
    msg: proto::Transition,
}

impl McapStoreWriter {
    /// Starts a store at `path` (written under a temporary name until `finish`).
    pub fn try_new(path: &Path, opts: StoreWriterOptions) -> Result<Self> {
        let out = TempOutput::new(path, opts.force)?;
        let file = File::create(out.path()).map_err(|e| Error::io(out.dest(), e))?;
        let mcap_err = |e| Error::mcap(path, e);
        // Chunks are closed by hand at episode ends, so the writer's own size trigger is off.
        let options = WriteOptions::new()
            .compression(match opts.compression {
                crate::Compression::Zstd => Some(::mcap::Compression::Zstd),
                crate::Compression::None => None,
            })
            .compression_level(1)
            // The chunks are small (1024 transitions) and the writer has a thread of its own:
            // zstd's own workers would only add a hand-off per chunk (measured: 2.1 s with
            // them against 1.4 s without, for a 1M-transition pickle on 2 cores).
            .compression_threads(0)
            .chunk_size(None)
            .library(format!("pbrl-store {}", env!("CARGO_PKG_VERSION")))
            .profile("pbrl");
        let mut writer = Writer::with_options(BufWriter::with_capacity(1 << 20, file), options).map_err(mcap_err)?;
        let fds = proto::FILE_DESCRIPTOR_SET;
        let ts = writer.add_schema(TRANSITION_SCHEMA, "protobuf", fds).map_err(mcap_err)?;
        let es = writer.add_schema(EPISODE_SCHEMA, "protobuf", fds).map_err(mcap_err)?;
        let none = BTreeMap::new();
        let transition_channel = writer.add_channel(ts, TRANSITION_TOPIC, "protobuf", &none).map_err(mcap_err)?;
        let episode_channel = writer.add_channel(es, EPISODE_TOPIC, "protobuf", &none).map_err(mcap_err)?;
        let sink = ChunkSink::new(writer).map_err(|e| Error::io(out.dest(), e))?;
        Ok(McapStoreWriter {
            stats: ObsStats::new(opts.obs_dim),
            opts,
            out,
            sink: Some(sink),
            transition_channel,
            episode_channel,
            episodes: Vec::new(),
            transitions: 0,
            chunk: EncodedChunk::default(),
            chunk_rows: 0,
            sequence: 0,
            msg: proto::Transition::default(),
        })
    }

    /// The options, for manifest fields known only at the end (the sources).
    pub(crate) fn options_mut(&mut self) -> &mut StoreWriterOptions {
        &mut self.opts
    }

    /// Encodes one episode, validated and in order ([`crate::StoreWriter`] checks both).
    pub(crate) fn encode_episode(&mut self, ep: &Episode) -> Result<()> {
        if self.sink.is_none() {
            return Err(Error::Poisoned);
        }
        let (od, ad) = (self.opts.obs_dim, self.opts.action_dim);
        let first_row = self.transitions;
        let target = self.opts.group_target_rows.unwrap_or(crate::DEFAULT_MCAP_CHUNK_ROWS).max(1);
        // An episode longer than a chunk starts one of its own and is cut every `target` rows,
        // so that a chunk (what a reader decompresses to reach any step of it) stays small
        // however long a recording's episode is; shorter episodes never straddle chunks.
        let long = ep.len() > target;
        if long {
            self.send_chunk()?;
        }
        for t in 0..ep.len() {
            if long && t > 0 && t % target == 0 {
                self.send_chunk()?;
            }
            let m = &mut self.msg;
            m.episode_id = ep.episode_id;
            m.step = t as u32;
            m.obs.clear();
            m.obs.extend_from_slice(&ep.obs[t * od..(t + 1) * od]);
            m.action.clear();
            m.action.extend_from_slice(&ep.action[t * ad..(t + 1) * ad]);
            m.reward = ep.reward[t];
            m.next_obs.clear();
            m.next_obs.extend_from_slice(&ep.next_obs[t * od..(t + 1) * od]);
            m.terminated = ep.terminated[t];
            m.truncated = ep.truncated[t];
            m.success = ep.success.as_ref().map(|s| s[t]);
            m.sim_state.clear();
            if let (Some(s), Some(d)) = (&ep.sim_state, self.opts.sim_state.as_ref().map(|s| s.dim)) {
                m.sim_state.extend_from_slice(&s[t * d..(t + 1) * d]);
            }
            m.frame = match (&ep.frames, &self.opts.frames) {
                (Some(f), Some(_)) => Some(f[t].clone()),
                _ => None,
            };
            m.encode(&mut self.chunk.bytes).expect("Vec grows as needed");
            let row = first_row + t as u64;
            let header = MessageHeader { channel_id: self.transition_channel, sequence: self.sequence, log_time: row, publish_time: row };
            self.sequence = self.sequence.wrapping_add(1);
            self.chunk.messages.push((header, self.chunk.bytes.len()));
        }
        let meta = ep.meta(first_row);
        self.episodes.push(proto::Episode {
            episode_id: meta.episode_id,
            source: meta.source,
            length: meta.length,
            r#return: meta.episode_return,
            success: meta.success,
            terminated: meta.terminated,
            truncated: meta.truncated,
            first_row,
        });
        self.stats.add_rows(&ep.obs);
        self.transitions += ep.len() as u64;
        if long {
            return self.send_chunk();
        }
        self.chunk_rows += ep.len();
        if self.chunk_rows >= target {
            self.send_chunk()?;
        }
        Ok(())
    }

    /// Hands the filled chunk to the writer thread.
    fn send_chunk(&mut self) -> Result<()> {
        self.chunk_rows = 0;
        let chunk = std::mem::take(&mut self.chunk);
        if chunk.messages.is_empty() {
            return Ok(());
        }
        let sink = self.sink.as_mut().ok_or(Error::Poisoned)?;
        if !sink.send(chunk) {
            let sink = self.sink.take().expect("checked above");
            let e = sink.finish().err().unwrap_or_else(|| ::mcap::McapError::Io(std::io::Error::other("the MCAP writer thread stopped")));
            return Err(Error::mcap(self.out.dest(), e));
        }
        Ok(())
    }

    /// Writes the episode chunk, the manifest and the summary, then renames the file to its
    /// final name.
    pub(crate) fn finish(mut self) -> Result<WriteSummary> {
        let path = self.out.dest().to_path_buf();
        let mcap_err = |e| Error::mcap(&path, e);
        self.send_chunk()?;
        let mut writer = self.sink.take().ok_or(Error::Poisoned)?.finish().map_err(mcap_err)?;
        for (i, e) in self.episodes.iter().enumerate() {
            let last = e.first_row + e.length as u64 - 1;
            let header = MessageHeader { channel_id: self.episode_channel, sequence: i as u32, log_time: last, publish_time: last };
            writer.write_to_known_channel(&header, &e.encode_to_vec()).map_err(mcap_err)?;
        }
        writer.flush().map_err(mcap_err)?;
        let (obs_mean, obs_std) = self.stats.mean_std();
        let manifest = Manifest {
            format: FORMAT_NAME.into(),
            version: Manifest::version_for(self.opts.sim_state.as_ref(), self.opts.frames.as_ref()),
            obs_dim: self.opts.obs_dim,
            action_dim: self.opts.action_dim,
            env: self.opts.env.clone(),
            episodes: self.episodes.len() as u64,
            transitions: self.transitions,
            obs_mean,
            obs_std,
            sources: self.opts.sources.clone(),
            writer: WriterInfo::default(),
            extra: self.opts.extra.clone(),
            sim_state: self.opts.sim_state.clone(),
            frames: self.opts.frames.clone(),
        };
        let metadata = Metadata {
            name: DATASET_METADATA.into(),
            metadata: BTreeMap::from([("manifest".to_string(), manifest.to_json())]),
        };
        writer.write_metadata(&metadata).map_err(mcap_err)?;
        writer.finish().map_err(mcap_err)?;
        let buf = writer.into_inner();
        let file = buf.into_inner().map_err(|e| Error::io(&path, e.into_error()))?;
        file.sync_all().map_err(|e| Error::io(&path, e))?;
        drop(file);
        let episodes = self.episodes.len() as u64;
        let path = self.out.commit()?;
        Ok(WriteSummary { path, kind: StoreKind::Mcap, episodes, transitions: self.transitions })
    }
}

/// Reads the summary section of an MCAP file (local or in a bucket) through the blob's
/// sequential reader ([`Blob::read_from`], 1 MiB ranges from a bucket): the summary reader
/// asks for each record separately, which from a bucket would otherwise be one request per
/// chunk index.
fn read_summary(path: &Path, blob: &Blob) -> Result<Summary> {
    let len = blob.size();
    let magic = ::mcap::MAGIC.len() as u64;
    if len < magic || blob.read_at(path, 0, magic as usize)? != ::mcap::MAGIC {
        return Err(Error::format(path, "not an MCAP file (bad start magic)"));
    }
    if len < 2 * magic || blob.read_at(path, len - magic, magic as usize)? != ::mcap::MAGIC {
        return Err(Error::format(path, "MCAP file is truncated or was not finished (no end magic)"));
    }
    // the summary reader's reads come in runs between seeks: one sequential reader per run
    let (mut pos, mut run) = (0u64, None::<Box<dyn Read + Send>>);
    let mut reader = SummaryReader::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| Error::mcap(path, e))? {
            SummaryReadEvent::ReadRequest(need) => {
                let r = match &mut run {
                    Some(r) => r,
                    None => run.insert(blob.read_from(path, pos)?),
                };
                let buf = reader.insert(need);
                let mut n = 0;
                while n < need {
                    match r.read(&mut buf[n..]).map_err(|e| Error::io(path, e))? {
                        0 => break,
                        k => n += k,
                    }
                }
                reader.notify_read(n);
                pos += n as u64;
            }
            SummaryReadEvent::SeekRequest(to) => {
                let target = match to {
                    SeekFrom::Start(o) => Some(o),
                    SeekFrom::End(d) => len.checked_add_signed(d),
                    SeekFrom::Current(d) => pos.checked_add_signed(d),
                };
                let target = target.ok_or_else(|| Error::format(path, "MCAP summary points before the start of the file"))?;
                if target != pos {
                    run = None;
                }
                pos = target;
                reader.notify_seeked(pos);
            }
        }
    }
    reader
        .finish()
        .ok_or_else(|| Error::format(path, "MCAP file has no summary section (it is unindexed or was not finished)"))
}

/// Messages of one topic (optionally a log-time range), in file order, decompressing one
/// chunk at a time.
struct TopicMessages {
    path: PathBuf,
    blob: Arc<Blob>,
    reader: IndexedReader,
}

impl TopicMessages {
    fn try_new(path: &Path, blob: &Arc<Blob>, summary: &Summary, topic: &str, range: Option<(u64, u64)>) -> Result<Self> {
        let mut opts = IndexedReaderOptions::new().with_order(ReadOrder::File).include_topics([topic]);
        if let Some((start, end_inclusive)) = range {
            opts = opts.starting_at(start).ending_at(end_inclusive);
        }
        let reader = IndexedReader::new_with_options(summary, opts).map_err(|e| Error::mcap(path, e))?;
        Ok(TopicMessages { path: path.to_path_buf(), blob: blob.clone(), reader })
    }

    /// Decodes the next message as `M`.
    fn next_decoded<M: prost::Message + Default>(&mut self) -> Option<Result<(MessageHeader, M)>> {
        loop {
            let request = match self.reader.next_event()? {
                Err(e) => return Some(Err(Error::mcap(&self.path, e))),
                Ok(IndexedReadEvent::Message { header, data }) => {
                    return Some(M::decode(data).map(|m| (header, m)).map_err(|e| {
                        Error::format(&self.path, format!("message {} at log_time {} is not a valid protobuf: {e}", header.sequence, header.log_time))
                    }));
                }
                Ok(IndexedReadEvent::ReadChunkRequest { offset, length }) => (offset, length),
            };
            let (offset, length) = request;
            let chunk = match self.blob.read_at(&self.path, offset, length) {
                Ok(b) => b,
                Err(e) => return Some(Err(e)),
            };
            if let Err(e) = self.reader.insert_chunk_record_data(offset, &chunk) {
                return Some(Err(Error::mcap(&self.path, e)));
            }
        }
    }
}

/// Reader of an MCAP store. Opening reads the summary, the manifest record and the
/// episode messages; transitions are decoded on demand.
pub struct McapStoreReader {
    path: PathBuf,
    /// The file, local or an object in a bucket (read by positioned reads).
    blob: Arc<Blob>,
    summary: Summary,
    manifest: Manifest,
    index: Vec<EpisodeMeta>,
    /// Log-time range of each episode's transitions.
    times: Vec<(u64, u64)>,
}

fn check_channel(path: &Path, summary: &Summary, topic: &str) -> Result<bool> {
    let Some(ch) = summary.channels.values().find(|c| c.topic == topic) else {
        return Ok(false);
    };
    if ch.message_encoding != "protobuf" {
        return Err(Error::format(path, format!("topic {topic} has message encoding '{}', expected protobuf", crate::excerpt(&ch.message_encoding))));
    }
    Ok(true)
}

impl McapStoreReader {
    /// Opens the store at `path`.
    pub fn try_new(path: &Path) -> Result<Self> {
        let blob = Arc::new(crate::object::open_file(path)?);
        let summary = read_summary(path, &blob)?;
        if !check_channel(path, &summary, TRANSITION_TOPIC)? {
            return Err(Error::format(path, format!("MCAP file has no {TRANSITION_TOPIC} channel; it is not a pbrl store")));
        }
        let manifest = match summary.metadata_indexes.iter().find(|m| m.name == DATASET_METADATA) {
            Some(mi) => {
                let buf = blob.read_at(path, mi.offset, mi.length as usize)?;
                let local = MetadataIndex { offset: 0, length: mi.length, name: mi.name.clone() };
                let record = ::mcap::read::metadata(&buf, &local).map_err(|e| Error::mcap(path, e))?;
                let text = record
                    .metadata
                    .get("manifest")
                    .ok_or_else(|| Error::format(path, format!("metadata record {DATASET_METADATA} has no 'manifest' entry")))?;
                Some(Manifest::from_json(path, text)?)
            }
            None => None,
        };
        let mut index = Vec::new();
        let mut times = Vec::new();
        if check_channel(path, &summary, EPISODE_TOPIC)? {
            let mut msgs = TopicMessages::try_new(path, &blob, &summary, EPISODE_TOPIC, None)?;
            while let Some(m) = msgs.next_decoded::<proto::Episode>() {
                let (_, e) = m?;
                if e.length == 0 {
                    return Err(Error::format(path, format!("episode {} has length 0", e.episode_id)));
                }
                times.push((e.first_row, e.first_row + e.length as u64 - 1));
                index.push(EpisodeMeta {
                    episode_id: e.episode_id,
                    source: e.source,
                    length: e.length,
                    episode_return: e.r#return,
                    success: e.success,
                    terminated: e.terminated,
                    truncated: e.truncated,
                    first_row: e.first_row,
                });
            }
        }
        let mut reader = McapStoreReader { path: path.to_path_buf(), blob, summary, manifest: placeholder_manifest(), index, times };
        match manifest {
            Some(m) if !reader.index.is_empty() || m.episodes == 0 => reader.manifest = m,
            other => reader.rebuild_from_transitions(other)?,
        }
        reader.validate()?;
        Ok(reader)
    }

    fn validate(&self) -> Result<()> {
        let m = &self.manifest;
        if self.index.len() as u64 != m.episodes {
            return Err(Error::format(&self.path, format!("{} episode messages, the manifest says {} episodes", self.index.len(), m.episodes)));
        }
        let total: u64 = self.index.iter().map(|e| e.length as u64).sum();
        if total != m.transitions {
            return Err(Error::format(&self.path, format!("episode lengths add up to {total}, the manifest says {} transitions", m.transitions)));
        }
        if self.index.windows(2).any(|w| w[1].episode_id <= w[0].episode_id) {
            return Err(Error::format(&self.path, "episode ids do not increase"));
        }
        Ok(())
    }

    /// One pass over the transitions to rebuild what a foreign writer left out.
    fn rebuild_from_transitions(&mut self, manifest: Option<Manifest>) -> Result<()> {
        let mut msgs = TopicMessages::try_new(&self.path, &self.blob, &self.summary, TRANSITION_TOPIC, None)?;
        let mut dims: Option<(usize, usize)> = None;
        let mut stats = ObsStats::new(0);
        let mut index: Vec<EpisodeMeta> = Vec::new();
        let mut times: Vec<(u64, u64)> = Vec::new();
        let mut rows = 0u64;
        let mut current: Option<Episode> = None;
        let finish = |ep: Episode, first: u64, t: (u64, u64), index: &mut Vec<EpisodeMeta>, times: &mut Vec<(u64, u64)>| {
            index.push(ep.meta(first));
            times.push(t);
        };
        let mut first_time = 0u64;
        let mut last_time = 0u64;
        let mut ep_first_row = 0u64;
        while let Some(m) = msgs.next_decoded::<proto::Transition>() {
            let (h, t) = m?;
            let (od, ad) = *dims.get_or_insert_with(|| {
                stats = ObsStats::new(t.obs.len());
                (t.obs.len(), t.action.len())
            });
            if t.obs.len() != od || t.next_obs.len() != od || t.action.len() != ad {
                return Err(Error::format(&self.path, format!("transition at log_time {} has widths obs {} / next_obs {} / action {}, earlier ones {od} / {od} / {ad}", h.log_time, t.obs.len(), t.next_obs.len(), t.action.len())));
            }
            let new_episode = current.as_ref().is_none_or(|e| e.episode_id != t.episode_id);
            if new_episode {
                if let Some(ep) = current.take() {
                    if t.episode_id <= ep.episode_id {
                        return Err(Error::format(&self.path, format!("episode {} follows episode {}: transitions must be grouped by increasing episode id", t.episode_id, ep.episode_id)));
                    }
                    finish(ep, ep_first_row, (first_time, last_time), &mut index, &mut times);
                }
                current = Some(Episode::new(t.episode_id, "mcap", od, ad));
                ep_first_row = rows;
                first_time = h.log_time;
            }
            let ep = current.as_mut().expect("set above");
            if t.step as usize != ep.len() {
                return Err(Error::format(&self.path, format!("episode {}: step {} where step {} was expected", t.episode_id, t.step, ep.len())));
            }
            // Only what the index needs is kept: rewards, flags, success.
            ep.reward.push(t.reward);
            ep.terminated.push(t.terminated);
            ep.truncated.push(t.truncated);
            if let Some(s) = t.success {
                ep.success.get_or_insert_with(Vec::new).push(s);
            }
            stats.add_rows(&t.obs);
            last_time = h.log_time;
            rows += 1;
        }
        if let Some(ep) = current.take() {
            finish(ep, ep_first_row, (first_time, last_time), &mut index, &mut times);
        }
        // Episode messages, where the writer left them, still name each episode's source.
        let labels: std::collections::HashMap<u64, String> = self.index.drain(..).map(|e| (e.episode_id, e.source)).collect();
        for e in &mut index {
            if let Some(l) = labels.get(&e.episode_id) {
                e.source = l.clone();
            }
        }
        let (od, ad) = dims.ok_or_else(|| Error::format(&self.path, "MCAP file has no transitions"))?;
        let (obs_mean, obs_std) = stats.mean_std();
        let mut m = manifest.unwrap_or_else(placeholder_manifest);
        if m.obs_dim != od && m.obs_dim != 0 {
            return Err(Error::DimMismatch { what: format!("{}: manifest obs_dim vs messages", self.path.display()), expected: m.obs_dim, found: od });
        }
        m.obs_dim = od;
        m.action_dim = ad;
        m.episodes = index.len() as u64;
        m.transitions = rows;
        m.obs_mean = obs_mean;
        m.obs_std = obs_std;
        self.index = index;
        self.times = times;
        self.manifest = m;
        Ok(())
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The episode index in store order.
    pub fn index(&self) -> &[EpisodeMeta] {
        &self.index
    }

    /// Reads the episode at `position` of the index (the chunk(s) its log-time range covers).
    pub fn read_episode_at(&self, position: usize) -> Result<Episode> {
        let meta = self.index.get(position).ok_or(Error::NoSuchEpisode { episode_id: position as u64 })?;
        let ep = self.read_range(position, 0, meta.length as usize)?;
        ep.check_length(meta, &self.path)?;
        Ok(ep)
    }

    /// Steps `start..start + len` of the episode at `position` (checked by the caller to lie
    /// inside it): the messages of their log-time range only (each step's `log_time` is its
    /// row), so only the chunks they lie in are read.
    pub fn read_steps_at(&self, position: usize, start: usize, len: usize) -> Result<Episode> {
        let ep = self.read_range(position, start, len)?;
        if ep.len() != len {
            let meta = &self.index[position];
            return Err(Error::format(&self.path, format!("episode {} has {} of steps {start}..{} (the index says {} steps)", meta.episode_id, ep.len(), start + len, meta.length)));
        }
        Ok(ep)
    }

    /// The transitions of steps `start..start + len` of the episode at `position`.
    fn read_range(&self, position: usize, start: usize, len: usize) -> Result<Episode> {
        let meta = self.index.get(position).ok_or(Error::NoSuchEpisode { episode_id: position as u64 })?;
        let (first, last) = self.times[position];
        // pbrl's writer stamps each step with its row, so a range of steps is a range of
        // log times; a foreign writer's clock may not be, and then the episode's whole range
        // is read and the steps outside the range skipped
        let rows = last - first + 1 == meta.length as u64;
        let range = if rows { (first + start as u64, first + (start + len.max(1)) as u64 - 1) } else { (first, last) };
        let mut msgs = TopicMessages::try_new(&self.path, &self.blob, &self.summary, TRANSITION_TOPIC, Some(range))?;
        let mut ep = Episode::new(meta.episode_id, meta.source.clone(), self.manifest.obs_dim, self.manifest.action_dim);
        while let Some(m) = msgs.next_decoded::<proto::Transition>() {
            let (_, t) = m?;
            if !rows && t.episode_id == meta.episode_id && !(start..start + len).contains(&(t.step as usize)) {
                continue;
            }
            self.append(&mut ep, t, start)?;
        }
        Ok(ep)
    }

    /// Appends a transition to `ep`, whose first step is the episode's step `step0`.
    fn append(&self, ep: &mut Episode, t: proto::Transition, step0: usize) -> Result<()> {
        let (od, ad) = (self.manifest.obs_dim, self.manifest.action_dim);
        if t.episode_id != ep.episode_id || t.step as usize != step0 + ep.len() {
            return Err(Error::format(&self.path, format!("expected episode {} step {}, found episode {} step {} (the log_time clock does not follow the pbrl layout)", ep.episode_id, step0 + ep.len(), t.episode_id, t.step)));
        }
        if t.obs.len() != od || t.next_obs.len() != od || t.action.len() != ad {
            return Err(Error::DimMismatch { what: format!("{}: episode {} step {} obs/next_obs/action widths ({}/{}/{})", self.path.display(), t.episode_id, t.step, t.obs.len(), t.next_obs.len(), t.action.len()), expected: od, found: t.obs.len() });
        }
        let first = ep.is_empty();
        ep.obs.extend_from_slice(&t.obs);
        ep.action.extend_from_slice(&t.action);
        ep.reward.push(t.reward);
        ep.next_obs.extend_from_slice(&t.next_obs);
        ep.terminated.push(t.terminated);
        ep.truncated.push(t.truncated);
        match t.success {
            Some(s) if first || ep.success.is_some() => ep.success.get_or_insert_with(Vec::new).push(s),
            _ => ep.success = None,
        }
        if let Some(s) = &self.manifest.sim_state {
            if t.sim_state.len() != s.dim {
                return Err(Error::DimMismatch { what: format!("{}: episode {} step {} sim_state width", self.path.display(), t.episode_id, t.step), expected: s.dim, found: t.sim_state.len() });
            }
            ep.sim_state.get_or_insert_with(Vec::new).extend_from_slice(&t.sim_state);
        }
        if self.manifest.frames.is_some() {
            let frame = t.frame.ok_or_else(|| Error::format(&self.path, format!("episode {} step {} has no frame (the manifest says the store has frames)", t.episode_id, t.step)))?;
            ep.frames.get_or_insert_with(Vec::new).push(frame);
        }
        Ok(())
    }

    /// Streams all episodes in store order, one chunk decompressed at a time.
    pub fn episodes(&self) -> Result<McapEpisodes<'_>> {
        Ok(McapEpisodes {
            msgs: TopicMessages::try_new(&self.path, &self.blob, &self.summary, TRANSITION_TOPIC, None)?,
            reader: self,
            next: 0,
            failed: false,
        })
    }
}

fn placeholder_manifest() -> Manifest {
    Manifest {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        obs_dim: 0,
        action_dim: 0,
        env: None,
        episodes: 0,
        transitions: 0,
        obs_mean: Vec::new(),
        obs_std: Vec::new(),
        sources: Vec::new(),
        writer: WriterInfo { tool: "unknown".into(), version: String::new() },
        extra: Default::default(),
        sim_state: None,
        frames: None,
    }
}

/// Iterator over an MCAP store's episodes; see [`McapStoreReader::episodes`].
pub struct McapEpisodes<'a> {
    reader: &'a McapStoreReader,
    msgs: TopicMessages,
    next: usize,
    failed: bool,
}

impl Iterator for McapEpisodes<'_> {
    type Item = Result<Episode>;
    fn next(&mut self) -> Option<Result<Episode>> {
        if self.failed || self.next >= self.reader.index.len() {
            return None;
        }
        let meta = &self.reader.index[self.next];
        let mut ep = Episode::for_meta(meta, self.reader.manifest.obs_dim, self.reader.manifest.action_dim);
        let result = (|| {
            while ep.len() < meta.length as usize {
                match self.msgs.next_decoded::<proto::Transition>() {
                    None => break,
                    Some(m) => self.reader.append(&mut ep, m?.1, 0)?,
                }
            }
            ep.check_length(meta, &self.reader.path)
        })();
        self.next += 1;
        match result {
            Ok(()) => Some(Ok(ep)),
            Err(e) => {
                self.failed = true;
                Some(Err(e))
            }
        }
    }
}
