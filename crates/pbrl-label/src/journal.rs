//! The labelling journal: JSON lines, append-only.
//!
//! The first line is the [`Header`]: the store and the candidate set it belongs to (paths and
//! SHA-256), the gold settings. Every later line is a [`Record`]: an [`Answer`] or an
//! [`Undo`]. An answer carries everything needed to use it without the candidates file (the
//! two segments' episode ids and starts, the length, what the teacher or gold set said), so
//! the journal alone becomes a preference set (`pbrl-data pairs STORE --labels JOURNAL`).
//!
//! Durability: each record is one `write` of one whole line under an exclusive file lock,
//! followed by `fsync`, before the server answers the page; a killed server loses at most the
//! answer it had not yet acknowledged. Several servers (one per annotator) may append to the
//! same journal. Undo is itself a record (nothing is ever rewritten): replaying the journal
//! ([`answers_of`]) applies it.
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

/// `format` of a journal's header.
pub const JOURNAL_FORMAT: &str = "pbrl-label-journal";
/// Version of the journal's records.
pub const JOURNAL_VERSION: u32 = 1;

/// The journal's first line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Always [`JOURNAL_FORMAT`].
    pub format: String,
    /// [`JOURNAL_VERSION`].
    pub version: u32,
    /// The store, as given when the journal was started.
    pub store: String,
    /// SHA-256 of the store's manifest (as in preference sets).
    pub store_manifest_sha256: String,
    /// The candidate pairs (a preference set of that store), as given.
    pub candidates: String,
    /// SHA-256 of the candidates file.
    pub candidates_sha256: String,
    /// The gold pairs (an oracle-labelled preference set of the same store), if any;
    /// without one, gold items are repeats of the annotator's earlier pairs, sides swapped.
    pub gold: Option<String>,
    /// SHA-256 of the gold file.
    pub gold_sha256: Option<String>,
    /// Chance of a gold item after each candidate.
    pub gold_rate: f64,
    /// Seed of the gold placement.
    pub seed: u64,
    /// When the journal was started (UTC, RFC 3339).
    pub created: String,
}

/// What the annotator pressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Choice {
    /// The segment shown on the left is better.
    Left,
    /// The segment shown on the right is better.
    Right,
    /// Equally good.
    Equal,
    /// No answer (cannot tell); dropped from the preference set, as the skip teacher's are.
    Skip,
}

impl Choice {
    /// The preference label in segment terms (1 = segment 1 preferred, 0 = segment 0, 0.5 =
    /// equal), given whether the page showed segment 1 on the left; `None` for a skip.
    pub fn label(self, swapped: bool) -> Option<f32> {
        match (self, swapped) {
            (Choice::Left, false) | (Choice::Right, true) => Some(0.0),
            (Choice::Right, false) | (Choice::Left, true) => Some(1.0),
            (Choice::Equal, _) => Some(0.5),
            (Choice::Skip, _) => None,
        }
    }
}

/// What an item of the queue is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ItemKind {
    /// A candidate pair: the labels the journal is for.
    Candidate,
    /// A candidate pair shown again, sides swapped (a consistency check).
    Repeat,
    /// A pair of the gold set, whose label is known.
    Gold,
}

/// One answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Answer {
    /// Who answered.
    pub annotator: String,
    /// Position in the annotator's queue.
    pub item: u64,
    /// What the item was.
    pub kind: ItemKind,
    /// The pair's id in its file (the candidates, or the gold set for gold items).
    pub pair_id: u64,
    /// Episode id of segment 0.
    pub episode_0: u64,
    /// First step of segment 0.
    pub start_0: u32,
    /// Episode id of segment 1.
    pub episode_1: u64,
    /// First step of segment 1.
    pub start_1: u32,
    /// Segment length.
    pub length: u32,
    /// Segment 1 was shown on the left.
    pub swapped: bool,
    /// The key pressed.
    pub choice: Choice,
    /// The label its file gives the pair (the gold label, or the candidates' teacher's),
    /// kept for the agreement report; never shown.
    pub expected: Option<f32>,
    /// Milliseconds from the pair appearing to the answer.
    pub ms: u64,
    /// When it was given (Unix milliseconds).
    pub at_unix_ms: u64,
}

impl Answer {
    /// The label in segment terms, `None` for a skip.
    pub fn label(&self) -> Option<f32> {
        self.choice.label(self.swapped)
    }
}

/// Takes back an annotator's last answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Undo {
    /// Whose answer.
    pub annotator: String,
    /// The item it answered (must be that annotator's last standing answer).
    pub item: u64,
    /// When (Unix milliseconds).
    pub at_unix_ms: u64,
}

/// A line of the journal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum Record {
    /// The first line.
    Header(Header),
    /// An answer.
    Answer(Answer),
    /// An undo.
    Undo(Undo),
}

/// Milliseconds since the Unix epoch.
pub fn now_unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as u64).unwrap_or(0)
}

/// `YYYY-MM-DDTHH:MM:SSZ` of Unix seconds (proleptic Gregorian, UTC).
pub fn rfc3339(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", secs / 3600, secs / 60 % 60, secs % 60)
}

/// Whether `path` is a labelling journal (its first line is a journal header).
pub fn is_journal(path: &Path) -> bool {
    let Ok(f) = std::fs::File::open(path) else { return false };
    let mut first = String::new();
    if std::io::BufReader::new(f).take(1 << 16).read_line(&mut first).is_err() {
        return false;
    }
    matches!(serde_json::from_str::<Record>(first.trim_end()), Ok(Record::Header(h)) if h.format == JOURNAL_FORMAT)
}

use std::io::Read as _;

/// The preference rows of a journal for `pbrl-data pairs --labels`: one annotator's standing
/// candidate answers, in the order given, skips left out (as the skip teacher's are), equal
/// as 0.5. `annotator` may be left out when the journal has one; the journal must belong to
/// the store whose manifest hash is `store_manifest_sha256`.
pub fn preference_rows(path: &Path, annotator: Option<&str>, store_manifest_sha256: &str) -> Result<Vec<pbrl_pairs::prefs::PrefRow>> {
    let (header, records) = read(path)?;
    if header.store_manifest_sha256 != store_manifest_sha256 {
        return Err(Error::format(path, format!("the journal labels another store ({}, manifest sha256 {}…)", header.store, &header.store_manifest_sha256[..12.min(header.store_manifest_sha256.len())])));
    }
    let names = annotators(&records);
    let who = match (annotator, names.as_slice()) {
        (Some(a), _) if names.iter().any(|n| n == a) => a.to_string(),
        (Some(a), _) => return Err(Error::format(path, format!("no answers by annotator {a:?} (the journal has {})", if names.is_empty() { "none".into() } else { names.join(", ") }))),
        (None, [one]) => one.clone(),
        (None, []) => return Err(Error::format(path, "the journal holds no answers yet")),
        (None, _) => return Err(Error::format(path, format!("the journal has several annotators ({}): choose one with --annotator", names.join(", ")))),
    };
    let rows: Vec<_> = answers_of(&records, &who)
        .into_iter()
        .filter(|a| a.kind == ItemKind::Candidate)
        .filter_map(|a| {
            a.label().map(|label| pbrl_pairs::prefs::PrefRow {
                pair_id: a.pair_id,
                episode_0: a.episode_0,
                start_0: a.start_0,
                episode_1: a.episode_1,
                start_1: a.start_1,
                length: a.length,
                label,
                return_0: 0.0,
                return_1: 0.0,
            })
        })
        .collect();
    if rows.is_empty() {
        return Err(Error::format(path, format!("{who} has labelled no candidate pair yet (every answer so far is a skip or a gold pair)")));
    }
    Ok(rows)
}

/// Reads a whole journal: its header and its records in order. A last line without its
/// newline (a write cut short) or any line that is not a record is an error naming the line.
pub fn read(path: &Path) -> Result<(Header, Vec<Record>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse(path, &bytes)
}

fn parse(path: &Path, bytes: &[u8]) -> Result<(Header, Vec<Record>)> {
    if bytes.is_empty() {
        return Err(Error::format(path, "labelling journal is empty (no header line)"));
    }
    if !bytes.ends_with(b"\n") {
        let keep = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |p| p + 1);
        return Err(Error::format(
            path,
            format!("the journal's last line is cut short (a write interrupted at byte {}); every answer before it is intact: `truncate -s {keep} {}` drops the partial line", bytes.len(), path.display()),
        ));
    }
    let mut header = None;
    let mut records = Vec::new();
    for (i, line) in bytes.split(|&b| b == b'\n').enumerate() {
        if line.is_empty() {
            continue;
        }
        let n = i + 1;
        let text = std::str::from_utf8(line).map_err(|_| Error::format(path, format!("line {n}: not UTF-8")))?;
        let rec: Record = serde_json::from_str(text).map_err(|e| Error::format(path, format!("line {n}: not a journal record ({e}): {}", pbrl_store::excerpt(text))))?;
        match (rec, header.is_none()) {
            (Record::Header(h), true) => {
                if h.format != JOURNAL_FORMAT || h.version != JOURNAL_VERSION {
                    return Err(Error::format(path, format!("line 1: journal format {} version {}, this build reads {JOURNAL_FORMAT} version {JOURNAL_VERSION}", h.format, h.version)));
                }
                header = Some(h);
            }
            (_, true) => return Err(Error::format(path, "not a labelling journal (its first line is not a journal header)")),
            (Record::Header(_), false) => return Err(Error::format(path, format!("line {n}: a second journal header"))),
            (r, false) => records.push(r),
        }
    }
    let header = header.ok_or_else(|| Error::format(path, "labelling journal has no header line"))?;
    Ok((header, records))
}

/// The standing answers of one annotator, in the order given, undos applied.
pub fn answers_of<'a>(records: &'a [Record], annotator: &str) -> Vec<&'a Answer> {
    let mut out: Vec<&Answer> = Vec::new();
    for r in records {
        match r {
            Record::Answer(a) if a.annotator == annotator => out.push(a),
            Record::Undo(u) if u.annotator == annotator && out.last().is_some_and(|a| a.item == u.item) => {
                out.pop();
            }
            _ => {}
        }
    }
    out
}

/// The annotators of a journal, in order of their first record.
pub fn annotators(records: &[Record]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for r in records {
        let name = match r {
            Record::Answer(a) => &a.annotator,
            Record::Undo(u) => &u.annotator,
            Record::Header(_) => continue,
        };
        if !out.iter().any(|n| n == name) {
            out.push(name.clone());
        }
    }
    out
}

/// A journal open for appending.
#[derive(Debug)]
pub struct Journal {
    path: PathBuf,
    file: std::fs::File,
    header: Header,
    records: Vec<Record>,
}

impl Journal {
    /// Opens the journal at `path`, or starts it with `header` when there is none. An existing
    /// journal must belong to the same store and candidates and have the same gold settings
    /// (each difference is an error naming the field); its records are read back.
    pub fn open_or_create(path: &Path, header: Header) -> Result<Journal> {
        match std::fs::OpenOptions::new().append(true).open(path) {
            Ok(file) => {
                let (found, records) = read(path)?;
                let differ = |what: &str, a: &dyn std::fmt::Debug, b: &dyn std::fmt::Debug| {
                    Error::format(path, format!("the journal was started with another {what} ({a:?}; now {b:?}): label into a new journal"))
                };
                if found.store_manifest_sha256 != header.store_manifest_sha256 {
                    return Err(differ("store", &found.store, &header.store));
                }
                if found.candidates_sha256 != header.candidates_sha256 {
                    return Err(differ("candidate set", &found.candidates, &header.candidates));
                }
                if found.gold_sha256 != header.gold_sha256 {
                    return Err(differ("gold set", &found.gold, &header.gold));
                }
                if found.gold_rate != header.gold_rate || found.seed != header.seed {
                    return Err(differ("--gold-rate/--seed", &(found.gold_rate, found.seed), &(header.gold_rate, header.seed)));
                }
                Ok(Journal { path: path.to_path_buf(), file, header: found, records })
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                pbrl_store::check_output_path(path, false)?;
                let file = std::fs::OpenOptions::new().append(true).create_new(true).open(path).map_err(|e| Error::io(path, e))?;
                let mut j = Journal { path: path.to_path_buf(), file, header: header.clone(), records: Vec::new() };
                j.write_line(&Record::Header(header))?;
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    // the new file's directory entry, durably
                    if let Ok(d) = std::fs::File::open(dir) {
                        let _ = d.sync_all();
                    }
                }
                Ok(j)
            }
            Err(e) => Err(Error::io(path, e)),
        }
    }

    /// The header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The records after the header, in order (this process's and, as of opening, others').
    pub fn records(&self) -> &[Record] {
        &self.records
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one record durably (one write of one line under an exclusive lock, then
    /// `fsync`).
    pub fn append(&mut self, record: Record) -> Result<()> {
        self.write_line(&record)?;
        self.records.push(record);
        Ok(())
    }

    fn write_line(&mut self, record: &Record) -> Result<()> {
        let mut line = serde_json::to_vec(record).expect("records serialise");
        line.push(b'\n');
        let path = &self.path;
        self.file.lock().map_err(|e| Error::io(path, e))?;
        let written = self.file.write_all(&line).and_then(|_| self.file.sync_data());
        let _ = self.file.unlock();
        written.map_err(|e| Error::io(path, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            format: JOURNAL_FORMAT.into(),
            version: JOURNAL_VERSION,
            store: "s".into(),
            store_manifest_sha256: "aa".into(),
            candidates: "c.parquet".into(),
            candidates_sha256: "bb".into(),
            gold: None,
            gold_sha256: None,
            gold_rate: 0.1,
            seed: 0,
            created: rfc3339(0),
        }
    }

    fn answer(who: &str, item: u64, choice: Choice) -> Record {
        Record::Answer(Answer {
            annotator: who.into(),
            item,
            kind: ItemKind::Candidate,
            pair_id: item,
            episode_0: 0,
            start_0: 0,
            episode_1: 1,
            start_1: 0,
            length: 25,
            swapped: false,
            choice,
            expected: None,
            ms: 10,
            at_unix_ms: 0,
        })
    }

    #[test]
    fn rfc3339_matches_known_dates() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        // `date -u -d @1798156800`: Fri Dec 25 00:00:00 UTC 2026
        assert_eq!(rfc3339(1_798_156_800), "2026-12-25T00:00:00Z");
        assert_eq!(rfc3339(951_782_400 + 3661), "2000-02-29T01:01:01Z");
    }

    #[test]
    fn swapped_sides_flip_the_label() {
        assert_eq!(Choice::Left.label(false), Some(0.0));
        assert_eq!(Choice::Left.label(true), Some(1.0));
        assert_eq!(Choice::Right.label(true), Some(0.0));
        assert_eq!(Choice::Equal.label(true), Some(0.5));
        assert_eq!(Choice::Skip.label(false), None);
    }

    #[test]
    fn append_reopen_and_undo() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("j.jsonl");
        let mut j = Journal::open_or_create(&p, header()).unwrap();
        j.append(answer("ana", 0, Choice::Left)).unwrap();
        j.append(answer("bo", 0, Choice::Right)).unwrap();
        j.append(answer("ana", 1, Choice::Right)).unwrap();
        j.append(Record::Undo(Undo { annotator: "ana".into(), item: 1, at_unix_ms: 0 })).unwrap();
        j.append(answer("ana", 1, Choice::Equal)).unwrap();
        drop(j);
        let j = Journal::open_or_create(&p, header()).unwrap();
        let ana: Vec<_> = answers_of(j.records(), "ana").iter().map(|a| (a.item, a.choice)).collect();
        assert_eq!(ana, vec![(0, Choice::Left), (1, Choice::Equal)]);
        assert_eq!(annotators(j.records()), vec!["ana".to_string(), "bo".to_string()]);
        // an undo of an item that is not the last standing answer changes nothing
        let recs = [answer("x", 0, Choice::Left), Record::Undo(Undo { annotator: "x".into(), item: 7, at_unix_ms: 0 })];
        assert_eq!(answers_of(&recs, "x").len(), 1);
    }

    #[test]
    fn another_candidate_set_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("j.jsonl");
        Journal::open_or_create(&p, header()).unwrap();
        let other = Header { candidates_sha256: "cc".into(), ..header() };
        let e = Journal::open_or_create(&p, other).unwrap_err().to_string();
        assert!(e.contains("another candidate set"), "{e}");
    }

    #[test]
    fn a_cut_last_line_is_reported_with_the_repair() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("j.jsonl");
        let mut j = Journal::open_or_create(&p, header()).unwrap();
        j.append(answer("ana", 0, Choice::Left)).unwrap();
        drop(j);
        let good = std::fs::metadata(&p).unwrap().len();
        std::fs::OpenOptions::new().append(true).open(&p).unwrap().write_all(b"{\"type\":\"answer\",\"annot").unwrap();
        let e = read(&p).unwrap_err().to_string();
        assert!(e.contains("cut short") && e.contains(&format!("truncate -s {good} ")), "{e}");
        let e = Journal::open_or_create(&p, header()).unwrap_err().to_string();
        assert!(e.contains("cut short"), "{e}");
        // a record that is not one, mid-file
        std::fs::write(&p, format!("{}\nnot json\n", serde_json::to_string(&Record::Header(header())).unwrap())).unwrap();
        let e = read(&p).unwrap_err().to_string();
        assert!(e.contains("line 2: not a journal record"), "{e}");
    }
}
