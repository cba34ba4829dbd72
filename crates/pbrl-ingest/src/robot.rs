//! Robot recordings (ROS 2 bags in MCAP, Foxglove JSON logs) into episodes, by a topic map.
//!
//! A map (TOML, `--map robot.toml`) says which message fields make a step:
//!
//! ```toml
//! env = "robot:arm"                 # recorded in the manifest (optional)
//! [tick]                            # a step at every message of one topic ...
//! topic = "/cmd_vel"
//! # rate_hz = 10.0                  # ... or on a clock, from the first message
//! [[obs]]                           # concatenated, in order
//! topic = "/joint_states"
//! field = "position"                # a dotted path to a number or an array of numbers
//! [[obs]]
//! topic = "/joint_states"
//! field = "velocity"
//! [[action]]
//! topic = "/cmd_vel"
//! field = "linear.x"
//! [reward]                          # optional: 0 where the map has none
//! topic = "/reward"
//! field = "data"
//! [termination]                     # optional: a status field, nonzero while terminal
//! topic = "/task_status"
//! field = "done"
//! [frames]                          # optional: a camera's compressed images, one per step
//! topic = "/camera/image/compressed" # sensor_msgs/msg/CompressedImage, foxglove.CompressedImage
//! field = "data"                    # (the default) JPEG or PNG bytes
//! [align]
//! method = "last"                   # a field's value at a tick: its last message ("linear":
//!                                   # interpolated between the messages either side)
//! max_staleness_ms = 50.0           # a field's value older than this at a tick is stale
//! on_stale = "split"                # end the episode there ("drop": skip the tick)
//! [episodes]
//! gap_ms = 1000.0                   # ticks further apart than this start a new episode
//! marker = "/episode_start"         # optional: every message of this topic starts one
//! ```
//!
//! **Alignment, exactly**: messages are taken in the file's order by `log_time`. At a tick at
//! time τ (the tick topic's message's `log_time`, after that message itself is taken in; or
//! `t0 + k / rate_hz`, emitted before the first message later than it), each field takes the
//! last message of its topic with `log_time ≤ τ`; if there is none or it is more than
//! `max_staleness_ms` old, the tick is stale. A field whose method is `linear` (`[align]
//! method`, or the field's own `method`, e.g. `"last"` for a command held between messages
//! beside interpolated joint states) takes instead, from the last message of its topic at
//! (t₀, v₀) with t₀ ≤ τ and the first later one at (t₁, v₁) with t₁ ≥ τ, element by element
//! in f64, `v₀ + (v₁ − v₀)·w` with `w = (τ − t₀)/(t₁ − t₀)` (just v₀ where t₀ = τ); it is
//! stale where either message is more than `max_staleness_ms` from τ, or there is no later
//! message before the file ends or its clock goes back. Such a tick waits, in order, for its
//! later messages: the wait is bounded by the staleness limit, so memory stays bounded.
//! Frames and the termination status always take their last value. Step t of an episode is tick t: `obs` and
//! `action` from it, `next_obs` from tick t + 1, so an episode of n ticks has n − 1 steps and
//! ends truncated (a recording has no true terminal). An episode ends at the end of a file,
//! at a stale tick (`on_stale = "split"`), at a gap of more than `gap_ms` between ticks, and
//! where the clock goes back (a message older than the one before it), and at every message
//! of the `marker` topic. Episodes of one tick give no step and are counted in the source's
//! notes. **Termination**: the `[termination]` field is read at each tick as the last value
//! at or before it (a status, so never stale; 0 before its first message); the tick where it
//! turns nonzero ends its episode, whose last step (the transition into that tick) is then
//! `terminated` rather than truncated, and the ticks while it stays nonzero give no steps (the
//! robot is being reset).
//!
//! Decoders: `cdr` messages by their `ros2msg` schema text ([`crate::ros2msg`]); `protobuf`
//! messages by reflection from the schema's `FileDescriptorSet` ([`crate::protobuf_msg`]);
//! `json` messages as JSON. A field may name a message whose fields are all numbers
//! (`pose.position`: x, y, z). Memory: the reader's block of the file, one episode's rows and the last message of each mapped topic.
use crate::ros2msg::{MsgDefs, Value};
use crate::{Error, Format, IngestOptions, Result, Sink, Source, SourceInfo};
use pbrl_store::Episode;
use serde::Deserialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// A topic map.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotMap {
    /// Environment id for the manifest.
    #[serde(default)]
    pub env: Option<String>,
    /// When a step is taken.
    pub tick: Tick,
    /// The observation's fields, concatenated in order.
    pub obs: Vec<FieldRef>,
    /// The action's fields, concatenated in order.
    pub action: Vec<FieldRef>,
    /// The reward's field (one number), if the recording has one.
    #[serde(default)]
    pub reward: Option<FieldRef>,
    /// A status field that is nonzero while the robot is in a terminal state.
    #[serde(default)]
    pub termination: Option<FieldRef>,
    /// A camera's images, kept as the store's per-step frames (aligned as every field is).
    #[serde(default)]
    pub frames: Option<FramesRef>,
    /// Alignment of the other topics to the tick.
    #[serde(default)]
    pub align: Align,
    /// Episode splits.
    #[serde(default)]
    pub episodes: Episodes,
}

/// When a step is taken.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tick {
    /// At every message of this topic.
    pub topic: Option<String>,
    /// Or at this rate from the first message.
    pub rate_hz: Option<f64>,
}

/// One field of one topic.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldRef {
    /// Topic.
    pub topic: String,
    /// Dotted path to a number, an array of numbers or a message of numbers (`position`,
    /// `linear.x`, `position[1]`, `pose.position`).
    pub field: String,
    /// This field's alignment, where it differs from `[align] method`.
    #[serde(default)]
    pub method: Option<Method>,
}

/// How a field's value at a tick is taken from its topic's messages.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The last message at or before the tick (a zero-order hold).
    #[default]
    Last,
    /// Linear interpolation between the last message at or before the tick and the first one
    /// at or after it.
    Linear,
}

/// The image field of a camera topic.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FramesRef {
    /// Topic.
    pub topic: String,
    /// The field holding the encoded image (JPEG or PNG bytes).
    #[serde(default = "default_frame_field")]
    pub field: String,
}

fn default_frame_field() -> String {
    "data".into()
}

/// Alignment rule.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Align {
    /// How fields take their value at a tick (a field's own `method` overrides it).
    #[serde(default)]
    pub method: Method,
    /// A value older than this at a tick is stale.
    #[serde(default = "default_staleness")]
    pub max_staleness_ms: f64,
    /// What a stale tick does.
    #[serde(default)]
    pub on_stale: OnStale,
}

impl Default for Align {
    fn default() -> Self {
        Align { method: Method::Last, max_staleness_ms: default_staleness(), on_stale: OnStale::Split }
    }
}

fn default_staleness() -> f64 {
    100.0
}

/// What a stale tick does.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnStale {
    /// The episode ends before it.
    #[default]
    Split,
    /// It is skipped.
    Drop,
}

/// Episode splits beyond the file's end.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Episodes {
    /// Ticks further apart than this start a new episode.
    #[serde(default = "default_gap")]
    pub gap_ms: f64,
    /// Every message of this topic starts a new episode.
    #[serde(default)]
    pub marker: Option<String>,
}

impl Default for Episodes {
    fn default() -> Self {
        Episodes { gap_ms: default_gap(), marker: None }
    }
}

fn default_gap() -> f64 {
    1000.0
}

impl RobotMap {
    /// Reads and checks a map file.
    pub fn read(path: &Path) -> Result<RobotMap> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let map: RobotMap = toml::from_str(&text).map_err(|e| Error::format(path, format!("not a topic map: {}", e.to_string().lines().next().unwrap_or(""))))?;
        match (&map.tick.topic, map.tick.rate_hz) {
            (Some(_), None) => {}
            (None, Some(r)) if r.is_finite() && r > 0.0 => {}
            _ => return Err(Error::format(path, "[tick] needs exactly one of topic or rate_hz (a positive number)")),
        }
        if map.obs.is_empty() || map.action.is_empty() {
            return Err(Error::format(path, "the map needs at least one [[obs]] and one [[action]] field"));
        }
        if !(map.align.max_staleness_ms.is_finite() && map.align.max_staleness_ms >= 0.0 && map.episodes.gap_ms.is_finite() && map.episodes.gap_ms > 0.0) {
            return Err(Error::format(path, "max_staleness_ms must be >= 0 and gap_ms > 0"));
        }
        if map.termination.as_ref().is_some_and(|f| f.method.is_some()) {
            return Err(Error::format(path, "[termination] takes no method: a status always takes its last value"));
        }
        Ok(map)
    }

    fn fields(&self) -> impl Iterator<Item = (&'static str, &FieldRef)> {
        self.obs.iter().map(|f| ("obs", f)).chain(self.action.iter().map(|f| ("action", f))).chain(self.reward.iter().map(|f| ("reward", f)))
    }

    fn method(&self, f: &FieldRef) -> Method {
        f.method.unwrap_or(self.align.method)
    }

    /// Every topic the map decodes.
    fn topics(&self) -> impl Iterator<Item = &String> {
        self.fields().map(|(_, f)| &f.topic).chain(self.termination.iter().map(|f| &f.topic)).chain(self.frames.iter().map(|f| &f.topic)).chain(self.tick.topic.iter())
    }
}

enum Decoder {
    Cdr(Box<MsgDefs>),
    Protobuf(Box<crate::protobuf_msg::ProtoDefs>),
    Json,
}

impl Decoder {
    fn decode(&self, data: &[u8]) -> std::result::Result<Value, String> {
        match self {
            Decoder::Cdr(d) => d.decode(data),
            Decoder::Protobuf(d) => d.decode(data),
            Decoder::Json => serde_json::from_slice::<serde_json::Value>(data).map(from_json).map_err(|e| format!("not JSON: {e}")),
        }
    }
}

fn from_json(v: serde_json::Value) -> Value {
    match v {
        serde_json::Value::Number(n) => Value::Num(n.as_f64().unwrap_or(f64::NAN)),
        serde_json::Value::Bool(b) => Value::Num(b as u8 as f64),
        serde_json::Value::String(s) => Value::Str(s),
        serde_json::Value::Array(a) => Value::Seq(a.into_iter().map(from_json).collect()),
        serde_json::Value::Object(o) => Value::Msg(o.into_iter().map(|(k, v)| (k.into(), from_json(v))).collect()),
        serde_json::Value::Null => Value::Seq(Vec::new()),
    }
}

/// One step's values before they become a transition.
struct Row {
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: f32,
    frame: Option<Vec<u8>>,
    /// The termination status turned nonzero at this tick: the transition into it ends the
    /// episode.
    done: bool,
}

/// A recording opened with its map.
pub struct RobotLogSource {
    path: PathBuf,
    map: RobotMap,
    label: String,
    dims: (usize, usize),
    topics: Vec<String>,
    /// The encoding of the first tick's frame, where the map has frames.
    frame_encoding: Option<&'static str>,
}

impl RobotLogSource {
    /// Opens `path` with `map`; the widths come from the first complete tick.
    pub fn open(path: &Path, map: &RobotMap, opts: &IngestOptions) -> Result<RobotLogSource> {
        let mut s = RobotLogSource { path: path.to_path_buf(), map: map.clone(), label: opts.label_for(path), dims: (0, 0), topics: Vec::new(), frame_encoding: None };
        let mut first: Option<(usize, usize)> = None;
        let mut encoding = None;
        s.walk(&mut |row| {
            first = Some((row.obs.len(), row.action.len()));
            encoding = row.frame.as_deref().and_then(pbrl_store::frame_encoding);
            false
        })?;
        s.frame_encoding = encoding;
        s.dims = first.ok_or_else(|| Error::format(path, "no tick has every mapped field (a log with no tick, or every value stale: see the map's [tick] and max_staleness_ms)"))?;
        Ok(s)
    }

    /// Runs the alignment over the file, handing each tick's row to `on_row` (`None`: an
    /// episode boundary). Stops when `on_row` returns false.
    fn walk(&mut self, on_row: &mut dyn FnMut(&Row) -> bool) -> Result<()> {
        self.walk_with(&mut |r| match r {
            Some(row) => on_row(row),
            None => true,
        })
    }

    fn walk_with(&mut self, emit: &mut dyn FnMut(Option<&Row>) -> bool) -> Result<()> {
        let path = self.path.clone();
        let mut file = std::fs::File::open(&path).map_err(|e| Error::io(&path, e))?;
        let map = &self.map;
        let wanted: Vec<&str> = map.topics().map(String::as_str).collect();
        let fields: Vec<(&'static str, &FieldRef, Method)> = map.fields().map(|(part, f)| (part, f, map.method(f))).collect();
        let mut decoders: HashMap<u16, Option<Decoder>> = HashMap::new();
        let mut last: HashMap<String, (u64, Value)> = HashMap::new();
        let mut seen_topics: Vec<String> = Vec::new();
        let stale_ns = (map.align.max_staleness_ms * 1e6) as u64;
        let gap_ns = (map.episodes.gap_ms * 1e6) as u64;
        let (mut prev_time, mut prev_tick): (Option<u64>, Option<u64>) = (None, None);
        let mut next_clock: Option<u64> = None;
        let period = map.tick.rate_hz.map(|r| (1e9 / r) as u64);
        // streamed from the file in blocks (the mcap crate's sans-io reader): memory does not
        // grow with the recording, as it would with the whole file mapped
        let mut reader = mcap::sans_io::MessageReader::new();
        let mut next_message = || -> Option<Result<mcap::Message<'static>>> {
            loop {
                match reader.next_event()? {
                    Ok(mcap::sans_io::MessageReadEvent::ReadRequest(n)) => {
                        let buf = reader.insert(n.max(1 << 16));
                        match std::io::Read::read(&mut file, buf) {
                            Ok(k) => reader.notify_read(k),
                            Err(e) => return Some(Err(Error::io(&path, e))),
                        }
                    }
                    Ok(mcap::sans_io::MessageReadEvent::Message(m)) => return Some(Ok(m)),
                    Err(e) => return Some(Err(Error::format(&path, format!("not a readable MCAP file: {e}")))),
                }
            }
        };
        let numbers = |f: &FieldRef, v: &Value| -> Result<Vec<f64>> {
            field_of(&path, &f.topic, &f.field, v)?.numbers().ok_or_else(|| Error::format(&path, format!("topic '{}' field '{}' is not a number or an array of numbers", f.topic, f.field)))
        };
        // one tick at time τ: its values, those still waiting for a later message, or stale
        let take = |tau: u64, last: &HashMap<String, (u64, Value)>| -> Result<Option<Pending>> {
            let mut p = Pending { tau, values: Vec::with_capacity(fields.len()), waits: Vec::new(), frame: None, terminal: false };
            if let Some(f) = &map.frames {
                let Some((t, v)) = fresh(last, &f.topic, tau, stale_ns) else { return Ok(None) };
                let bytes = field_of(&path, &f.topic, &f.field, v)?.bytes().ok_or_else(|| Error::format(&path, format!("topic '{}' field '{}' is not a run of bytes (an encoded image)", f.topic, f.field)))?;
                if pbrl_store::frame_encoding(&bytes).is_none() {
                    return Err(Error::format(&path, format!("topic '{}' field '{}' at log_time {t} is neither a JPEG nor a PNG image (first bytes {:02x?}); raw images are not kept as frames", f.topic, f.field, &bytes[..bytes.len().min(4)])));
                }
                p.frame = Some(bytes);
            }
            for (i, (part, f, method)) in fields.iter().enumerate() {
                let Some((t, v)) = fresh(last, &f.topic, tau, stale_ns) else { return Ok(None) };
                let nums = numbers(f, v)?;
                if *part == "reward" && nums.len() != 1 {
                    return Err(Error::format(&path, format!("the reward field '{}' of topic '{}' holds {} numbers, not one", f.field, f.topic, nums.len())));
                }
                if *method == Method::Linear && t < tau {
                    p.waits.push(Wait { field: i, t0: t, v0: nums.clone() });
                }
                p.values.push(nums);
            }
            p.terminal = match &map.termination {
                // the termination status at τ: its last value at or before it, 0 before the first
                Some(f) => match last.get(&f.topic) {
                    Some((_, v)) => match field_of(&path, &f.topic, &f.field, v)?.numbers().as_deref() {
                        Some([n]) => *n != 0.0,
                        _ => return Err(Error::format(&path, format!("the termination field '{}' of topic '{}' is not one number or bool", f.field, f.topic))),
                    },
                    None => false,
                },
                None => false,
            };
            Ok(Some(p))
        };
        // the ticks and boundaries not yet handed on, in order: a tick waits at the front
        // until its interpolated fields have their later messages (at most max_staleness_ms)
        let mut queue: std::collections::VecDeque<Event> = std::collections::VecDeque::new();
        let tick = |tau: u64, last: &HashMap<String, (u64, Value)>, prev_tick: &mut Option<u64>, queue: &mut std::collections::VecDeque<Event>| -> Result<()> {
            if prev_tick.is_some_and(|p| tau < p || tau - p > gap_ns) {
                queue.push_back(Event::Boundary);
            }
            *prev_tick = Some(tau);
            queue.push_back(match take(tau, last)? {
                Some(p) => Event::Tick(p),
                None => Event::Stale,
            });
            Ok(())
        };
        // a message at t1: the waits it answers (its topic's later value) or ends (it is more
        // than the staleness limit past their tick, so no later message can be near enough)
        let answer = |queue: &mut std::collections::VecDeque<Event>, t1: u64, topic: Option<(&str, &Value)>| -> Result<()> {
            for e in queue.iter_mut() {
                let Event::Tick(p) = e else { continue };
                if p.waits.is_empty() {
                    continue;
                }
                if t1 - p.tau.min(t1) > stale_ns {
                    *e = Event::Stale;
                    continue;
                }
                let Some((name, v)) = topic else { continue };
                let mut k = 0;
                while k < p.waits.len() {
                    let w = &p.waits[k];
                    let f = fields[w.field].1;
                    if f.topic != name {
                        k += 1;
                        continue;
                    }
                    let v1 = numbers(f, v)?;
                    if v1.len() != w.v0.len() {
                        return Err(Error::format(&path, format!("topic '{}' field '{}' holds {} numbers at log_time {t1} and {} before it: interpolation needs one length", f.topic, f.field, v1.len(), w.v0.len())));
                    }
                    let weight = (p.tau - w.t0) as f64 / (t1 - w.t0) as f64;
                    p.values[w.field] = w.v0.iter().zip(&v1).map(|(a, b)| a + (b - a) * weight).collect();
                    p.waits.swap_remove(k);
                }
            }
            Ok(())
        };
        // everything at the front that is settled goes on, in order
        let mut in_terminal = false;
        let mut settle = |queue: &mut std::collections::VecDeque<Event>, end: bool, emit: &mut dyn FnMut(Option<&Row>) -> bool| -> bool {
            while let Some(e) = queue.front() {
                if matches!(e, Event::Tick(p) if !p.waits.is_empty()) && !end {
                    return true;
                }
                let go = match queue.pop_front().expect("front") {
                    Event::Boundary => emit(None),
                    Event::Tick(p) if p.waits.is_empty() => {
                        let mut row = Row { obs: Vec::new(), action: Vec::new(), reward: 0.0, frame: p.frame, done: false };
                        for ((part, _, _), nums) in fields.iter().zip(&p.values) {
                            match *part {
                                "obs" => row.obs.extend(nums.iter().map(|&n| n as f32)),
                                "action" => row.action.extend(nums.iter().map(|&n| n as f32)),
                                _ => row.reward = nums[0] as f32,
                            }
                        }
                        if p.terminal {
                            if std::mem::replace(&mut in_terminal, true) {
                                true // still terminal: no step
                            } else {
                                row.done = true;
                                emit(Some(&row)) && emit(None)
                            }
                        } else {
                            in_terminal = false;
                            emit(Some(&row))
                        }
                    }
                    // stale, or still waiting at the end of the file or a clock jump
                    _ if map.align.on_stale == OnStale::Split => emit(None),
                    _ => true,
                };
                if !go {
                    return false;
                }
            }
            true
        };
        let mut seen_marker = false;
        while let Some(m) = next_message() {
            let m = m?;
            let c = &m.channel;
            if !seen_topics.contains(&c.topic) {
                seen_topics.push(c.topic.clone());
            }
            if prev_time.is_some_and(|p| m.log_time < p) {
                // the clock went back: a new episode; what waits for a later message gets none
                queue.push_back(Event::Boundary);
                if !settle(&mut queue, true, emit) {
                    return Ok(());
                }
            }
            prev_time = Some(m.log_time);
            if let Some(p) = period {
                let first = *next_clock.get_or_insert(m.log_time);
                let mut tau = first;
                while tau < m.log_time {
                    tick(tau, &last, &mut prev_tick, &mut queue)?;
                    tau += p;
                }
                next_clock = Some(tau);
            }
            if map.episodes.marker.as_deref() == Some(c.topic.as_str()) {
                seen_marker = true;
                queue.push_back(Event::Boundary); // a marker: a new episode from the next tick
            }
            if !wanted.contains(&c.topic.as_str()) {
                answer(&mut queue, m.log_time, None)?;
                if !settle(&mut queue, false, emit) {
                    return Ok(());
                }
                continue;
            }
            let dec = decoders.entry(c.id).or_insert_with(|| match (c.message_encoding.as_str(), c.schema.as_ref()) {
                ("cdr", Some(s)) if s.encoding == "ros2msg" => MsgDefs::parse(&s.name, &String::from_utf8_lossy(&s.data)).ok().map(|d| Decoder::Cdr(Box::new(d))),
                ("protobuf", Some(s)) if s.encoding == "protobuf" => crate::protobuf_msg::ProtoDefs::parse(&s.name, &s.data).ok().map(|d| Decoder::Protobuf(Box::new(d))),
                ("json", _) => Some(Decoder::Json),
                _ => None,
            });
            let Some(dec) = dec else {
                let why = match c.schema.as_ref() {
                    Some(s) if s.encoding == "ros2msg" => MsgDefs::parse(&s.name, &String::from_utf8_lossy(&s.data)).err().unwrap_or_default(),
                    Some(s) if s.encoding == "protobuf" => crate::protobuf_msg::ProtoDefs::parse(&s.name, &s.data).err().unwrap_or_default(),
                    Some(s) => format!("message encoding '{}' with schema encoding '{}' is not decoded here (cdr with ros2msg, protobuf, and json are)", c.message_encoding, s.encoding),
                    None => format!("message encoding '{}' without a schema is not decoded here", c.message_encoding),
                };
                return Err(Error::format(&path, format!("topic '{}' does not decode: {why}", c.topic)));
            };
            let v = dec.decode(&m.data).map_err(|e| Error::format(&path, format!("topic '{}' message at log_time {}: {e}", c.topic, m.log_time)))?;
            answer(&mut queue, m.log_time, Some((&c.topic, &v)))?;
            last.insert(c.topic.clone(), (m.log_time, v));
            if map.tick.topic.as_deref() == Some(c.topic.as_str()) {
                tick(m.log_time, &last, &mut prev_tick, &mut queue)?;
            }
            if !settle(&mut queue, false, emit) {
                return Ok(());
            }
        }
        if !settle(&mut queue, true, emit) {
            return Ok(());
        }
        self.topics = seen_topics;
        if let (Some(marker), false) = (&map.episodes.marker, seen_marker) {
            return Err(Error::format(&path, format!("the map's marker topic '{marker}' is not in the recording (its topics: {})", self.topics.join(", "))));
        }
        for topic in map.topics() {
            if !self.topics.contains(topic) {
                return Err(Error::format(&path, format!("the map's topic '{topic}' is not in the recording (its topics: {})", self.topics.join(", "))));
            }
        }
        emit(None);
        Ok(())
    }
}

/// Field `field` of a message of `topic` (of the recording at `path`).
fn field_of<'a>(path: &Path, topic: &str, field: &str, v: &'a Value) -> Result<&'a Value> {
    v.at(field).ok_or_else(|| Error::format(path, format!("topic '{topic}' has no field '{field}' (its fields: {})", v.field_names().join(", "))))
}

/// A topic's last message, where it is recent enough for a tick at τ: at most `stale_ns`
/// old, and not stamped after the tick (as before a clock jump).
fn fresh<'a>(last: &'a HashMap<String, (u64, Value)>, topic: &str, tau: u64, stale_ns: u64) -> Option<(u64, &'a Value)> {
    last.get(topic).filter(|(t, _)| *t <= tau && tau - t <= stale_ns).map(|(t, v)| (*t, v))
}

/// A tick taken in: each mapped field's numbers (in the map's order), those of its
/// interpolated fields still waiting for their topic's next message, and its frame.
struct Pending {
    tau: u64,
    values: Vec<Vec<f64>>,
    waits: Vec<Wait>,
    frame: Option<Vec<u8>>,
    /// The termination status at the tick.
    terminal: bool,
}

/// An interpolated field of a tick, from its topic's last message before the tick.
struct Wait {
    field: usize,
    t0: u64,
    v0: Vec<f64>,
}

/// What the alignment hands on, in order.
enum Event {
    Tick(Pending),
    /// A tick without every mapped field (stale or missing), or whose later messages never
    /// came.
    Stale,
    /// An episode ends here.
    Boundary,
}

impl Source for RobotLogSource {
    fn dims(&self) -> (usize, usize) {
        self.dims
    }

    fn env(&self) -> Option<String> {
        self.map.env.clone()
    }

    fn format(&self) -> Format {
        Format::McapRecording
    }

    fn frames(&self) -> Option<pbrl_store::Frames> {
        let f = self.map.frames.as_ref()?;
        Some(pbrl_store::Frames { encoding: self.frame_encoding?.into(), source: format!("{}.{}", f.topic, f.field) })
    }

    fn stream(&mut self, first_episode_id: u64, sink: &mut Sink<'_>) -> Result<SourceInfo> {
        let (od, ad) = self.dims;
        let path = self.path.clone();
        let label = self.label.clone();
        let encoding = self.frame_encoding;
        let mut rows: Vec<Row> = Vec::new();
        let (mut next_id, mut transitions, mut short) = (first_episode_id, 0u64, 0u64);
        let mut failure: Option<Error> = None;
        let mut flush = |rows: &mut Vec<Row>, next_id: &mut u64, transitions: &mut u64, short: &mut u64| -> Result<()> {
            if rows.len() < 2 {
                *short += rows.len().min(1) as u64;
                rows.clear();
                return Ok(());
            }
            let mut ep = Episode::new(*next_id, label.clone(), od, ad);
            let n = rows.len() - 1;
            let terminal = rows[n].done;
            for t in 0..n {
                ep.push_step(&rows[t].obs, &rows[t].action, rows[t].reward, &rows[t + 1].obs, t + 1 == n && terminal, t + 1 == n && !terminal, None);
            }
            if encoding.is_some() {
                ep.frames = Some(rows[..n].iter_mut().map(|r| r.frame.take().unwrap_or_default()).collect());
            }
            *next_id += 1;
            *transitions += n as u64;
            rows.clear();
            sink(ep).map_err(Error::from)
        };
        self.walk_with(&mut |r| {
            let result = match r {
                Some(row) if row.obs.len() != od || row.action.len() != ad => Err(Error::format(&path, format!("a tick's obs/action widths {}/{} differ from the first tick's {od}/{ad} (a mapped array changed its length)", row.obs.len(), row.action.len()))),
                Some(row) if encoding.is_some() && row.frame.as_deref().and_then(pbrl_store::frame_encoding) != encoding => Err(Error::format(
                    &path,
                    format!("a tick's frame is {}, the first tick's is {} (a store keeps frames in one encoding)", row.frame.as_deref().and_then(pbrl_store::frame_encoding).unwrap_or("missing"), encoding.unwrap_or("")),
                )),
                Some(row) => {
                    rows.push(Row { obs: row.obs.clone(), action: row.action.clone(), reward: row.reward, frame: row.frame.clone(), done: row.done });
                    Ok(())
                }
                None => flush(&mut rows, &mut next_id, &mut transitions, &mut short),
            };
            match result {
                Ok(()) => true,
                Err(e) => {
                    failure = Some(e);
                    false
                }
            }
        })?;
        if let Some(e) = failure {
            return Err(e);
        }
        flush(&mut rows, &mut next_id, &mut transitions, &mut short)?;
        if next_id == first_episode_id {
            return Err(Error::format(&path, format!("no two consecutive ticks have every mapped field, so there is no step ({short} single ticks): see the map's [tick] and max_staleness_ms")));
        }
        let mut notes = Vec::new();
        if short > 0 {
            notes.push(format!("{short} episodes of a single tick gave no step"));
        }
        if self.map.reward.is_none() {
            notes.push("no reward in the map: reward 0".into());
        }
        Ok(SourceInfo {
            path: path.display().to_string(),
            sha256: String::new(),
            format: Format::McapRecording.name().into(),
            boundaries: Some(format!("topic map: tick {}, staleness {} ms ({:?}), gap {} ms", self.map.tick.topic.clone().unwrap_or_else(|| format!("{} Hz", self.map.tick.rate_hz.unwrap_or(0.0))), self.map.align.max_staleness_ms, self.map.align.on_stale, self.map.episodes.gap_ms)),
            episodes: next_id - first_episode_id,
            transitions,
            notes,
        })
    }
}
