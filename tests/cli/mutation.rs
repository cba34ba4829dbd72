//! Readers that survive mutation: every fixture format (LiRE pickles of protocols 2–5, IPL
//! npz, D4RL HDF5, Minari, foreign MCAP) and the files of our own stores and preference sets,
//! mutated a fixed number of times with a seeded generator, each mutant read by `inspect` and
//! `convert`. Two kinds of mutants:
//!
//! * bytes: bit flips, truncation, zeroed and duplicated blocks, extreme integers;
//! * structure: the format's own fields rewritten with values a reader must not trust —
//!   npy header fields (descr, shape, fortran_order) with non-ASCII and overlong values and
//!   wrong header lengths; pickle opcodes whose length prefixes lie or whose strings hold
//!   multi-byte characters; MCAP record lengths; Parquet footer lengths; JSON numbers and
//!   strings out of range.
//!
//! Every run must end within a time box, without a panic; a failure must be exit 1 with one
//! printable line on stderr that names the file, and leave nothing behind. `PBRL_MUTANTS=N`
//! runs N of each kind per file instead of the default (a longer search), and
//! `PBRL_MUTANT_SEED=S` (an integer) draws other mutants than the default seed's;
//! `PBRL_MUTANT_KEEP=DIR` also writes every mutant to DIR, to replay a failure by hand.
use crate::util::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Mutants of each kind per input file (`PBRL_MUTANTS` overrides).
const MUTANTS: usize = 12;

fn mutants() -> usize {
    std::env::var("PBRL_MUTANTS").ok().and_then(|v| v.parse().ok()).unwrap_or(MUTANTS)
}

/// Which mutations [`survive`] makes.
#[derive(Clone, Copy)]
enum Kind {
    Bytes,
    Structure,
}
/// Time box of one command.
const TIME_BOX: Duration = Duration::from_secs(30);

/// xorshift64*: the mutants are the same on every run.
struct Gen(u64);

impl Gen {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// One mutation of `b`, described.
fn mutate(g: &mut Gen, b: &mut Vec<u8>) -> String {
    let n = b.len().max(1);
    match g.below(5) {
        0 => {
            let k = 1 + g.below(8);
            for _ in 0..k {
                let i = g.below(n).min(b.len().saturating_sub(1));
                if !b.is_empty() {
                    b[i] ^= 1 << g.below(8);
                }
            }
            format!("{k} bit flips")
        }
        1 => {
            let at = g.below(n);
            b.truncate(at);
            format!("truncated at {at}")
        }
        2 => {
            let (at, len) = (g.below(n), 1 + g.below(256));
            let end = (at + len).min(b.len());
            b[at.min(end)..end].fill(0);
            format!("zeroed {at}..{end}")
        }
        3 => {
            let (at, len) = (g.below(n), 1 + g.below(512));
            let end = (at + len).min(b.len());
            let block = b[at.min(end)..end].to_vec();
            let to = g.below(b.len() + 1);
            b.splice(to..to, block);
            format!("duplicated {at}..{end} at {to}")
        }
        _ => {
            let v: [u8; 8] = [[0xff; 8], [0x7f, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff], [0x80, 0, 0, 0, 0, 0, 0, 0], [0xff, 0xff, 0xff, 0x7f, 0, 0, 0, 0]][g.below(4)];
            let at = g.below(n.saturating_sub(8).max(1));
            if b.len() >= at + 8 {
                b[at..at + 8].copy_from_slice(&v);
            }
            format!("extreme integer at {at}")
        }
    }
}

/// Values a length or count field must not be trusted with.
fn bad_length(g: &mut Gen, real: u64, max: u64) -> u64 {
    [0, real.wrapping_sub(1), real + 1, real.wrapping_mul(2) + 7, max, max / 2 + 1, u32::MAX as u64 + 1][g.below(7)].min(max)
}

/// Texts a header field must not be trusted with: non-ASCII first, inside, overlong.
fn bad_text(g: &mut Gen) -> String {
    ["\u{e9}4", "<\u{e9}4", "<f\u{2074}", "\u{1F600}", "\u{e9}", "<f4\u{301}", &"x".repeat(5000), "", "<f", "<f18446744073709551617"][g.below(10)].to_string()
}

/// One structural mutation of `b`, a file named `name`, or None if it has no structure known here.
fn mutate_structure(g: &mut Gen, name: &str, b: &mut Vec<u8>) -> Option<String> {
    if name.ends_with(".npz") {
        npz_structure(g, b)
    } else if name.ends_with(".pkl") {
        pickle_structure(g, b)
    } else if name.ends_with(".mcap") {
        mcap_structure(g, b)
    } else if name.ends_with(".parquet") {
        parquet_structure(g, b)
    } else if name.ends_with(".json") {
        json_structure(g, b)
    } else {
        None
    }
}

/// Rewrites one member's npy header (the zip is written again, stored, CRCs right).
fn npz_structure(g: &mut Gen, b: &mut Vec<u8>) -> Option<String> {
    use std::io::{Read, Write};
    let mut zin = zip::ZipArchive::new(std::io::Cursor::new(b.clone())).ok()?;
    let names: Vec<String> = zin.file_names().map(String::from).collect();
    let target = names.get(g.below(names.len()))?.clone();
    let mut out = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let mut how = String::new();
    for n in &names {
        let mut data = Vec::new();
        zin.by_name(n).ok()?.read_to_end(&mut data).ok()?;
        if *n == target && data.len() > 10 {
            let hlen = u16::from_le_bytes([data[8], data[9]]) as usize;
            let header = String::from_utf8_lossy(&data[10..(10 + hlen).min(data.len())]).into_owned();
            let body = data[(10 + hlen).min(data.len())..].to_vec();
            let (new_header, what) = match g.below(7) {
                0 => (regex_field(&header, "descr", &format!("'{}'", bad_text(g))), "descr"),
                1 => (regex_field(&header, "descr", &bad_text(g)), "descr unquoted"),
                2 => (regex_field(&header, "shape", ["(\u{e9},)", "(18446744073709551616,)", "(-1, 3)", "()", "(3, 99999999999)", "(3,", &format!("({})", "9,".repeat(3000))][g.below(7)]), "shape"),
                3 => (regex_field(&header, "fortran_order", ["True\u{e9}", "\u{e9}", "1"][g.below(3)]), "fortran_order"),
                4 => (header.replacen("'shape'", "'sh\u{e9}pe'", 1), "shape key"),
                5 => (format!("{}{}", header, "\u{e9}".repeat(1 + g.below(100))), "trailing non-ASCII"),
                _ => (header.clone(), "header length"),
            };
            let nb = new_header.into_bytes();
            let declared = if what == "header length" { bad_length(g, hlen as u64, u16::MAX as u64) as usize } else { nb.len().min(u16::MAX as usize) };
            let mut d = data[..8].to_vec();
            d.extend_from_slice(&(declared as u16).to_le_bytes());
            d.extend_from_slice(&nb);
            d.extend_from_slice(&body);
            data = d;
            how = format!("npy {what} of {n}");
        }
        out.start_file(n.as_str(), opts).ok()?;
        out.write_all(&data).ok()?;
    }
    *b = out.finish().ok()?.into_inner();
    Some(how)
}

/// `header` with the value of `'key': …` (up to the next `, '` or `}`) replaced by `value`.
fn regex_field(header: &str, key: &str, value: &str) -> String {
    let k = format!("'{key}':");
    let Some(i) = header.find(&k) else { return header.to_string() };
    let start = i + k.len();
    let rest = &header[start..];
    let end = rest.find(", '").or_else(|| rest.find('}')).unwrap_or(rest.len());
    format!("{} {}{}", &header[..start], value, &rest[end..])
}

/// Lies in a length-prefixed pickle opcode, or a multi-byte character in its string.
fn pickle_structure(g: &mut Gen, b: &mut Vec<u8>) -> Option<String> {
    // (opcode, width of its length prefix): SHORT_BINUNICODE, SHORT_BINBYTES, BINUNICODE,
    // BINBYTES, FRAME, BINUNICODE8, BINBYTES8, BYTEARRAY8
    const OPS: [(u8, usize); 8] = [(0x8c, 1), (b'C', 1), (b'X', 4), (b'B', 4), (0x95, 8), (0x8d, 8), (0x8e, 8), (0x96, 8)];
    let len_at = |b: &[u8], i: usize, w: usize| -> Option<u64> { b.get(i + 1..i + 1 + w).map(|s| s.iter().rev().fold(0u64, |a, &x| (a << 8) | x as u64)) };
    // candidates whose length fits the file (most are real opcodes)
    let cands: Vec<(usize, usize)> = (0..b.len())
        .filter_map(|i| OPS.iter().find(|o| o.0 == b[i]).map(|o| (i, o.1)))
        .filter(|&(i, w)| len_at(b, i, w).is_some_and(|l| (i + 1 + w) as u64 + l <= b.len() as u64 && l > 0))
        .collect();
    let &(i, w) = cands.get(g.below(cands.len()))?;
    let real = len_at(b, i, w)?;
    if g.below(3) == 0 && real >= 2 {
        // a valid UTF-8 two-byte character where the text starts (e.g. a dtype code)
        let s = i + 1 + w;
        b[s] = 0xC3;
        b[s + 1] = 0xA9;
        return Some(format!("two-byte character in the string of opcode {:#04x} at {i}", b[i]));
    }
    let max = if w == 8 { u64::MAX } else { (1u64 << (8 * w)) - 1 };
    let v = bad_length(g, real, max);
    for k in 0..w {
        b[i + 1 + k] = (v >> (8 * k)) as u8;
    }
    Some(format!("length {real} -> {v} of opcode {:#04x} at {i}", b[i]))
}

/// A lying length in one of the file's top-level MCAP records.
fn mcap_structure(g: &mut Gen, b: &mut Vec<u8>) -> Option<String> {
    let mut records = Vec::new();
    let mut pos = 8usize;
    while pos + 9 <= b.len().saturating_sub(8) {
        let l = u64::from_le_bytes(b[pos + 1..pos + 9].try_into().unwrap());
        records.push((pos, l));
        match pos.checked_add(9).and_then(|p| p.checked_add(l as usize)) {
            Some(next) if next <= b.len() => pos = next,
            _ => break,
        }
    }
    let &(at, real) = records.get(g.below(records.len()))?;
    let v = bad_length(g, real, u64::MAX);
    b[at + 1..at + 9].copy_from_slice(&v.to_le_bytes());
    Some(format!("MCAP record (opcode {:#04x}) at {at}: length {real} -> {v}", b[at]))
}

/// A lying footer length in a Parquet file (`len(metadata)` before the closing `PAR1`).
fn parquet_structure(g: &mut Gen, b: &mut Vec<u8>) -> Option<String> {
    if b.len() < 12 || &b[b.len() - 4..] != b"PAR1" {
        return None;
    }
    let at = b.len() - 8;
    let real = u32::from_le_bytes(b[at..at + 4].try_into().unwrap()) as u64;
    let v = bad_length(g, real, u32::MAX as u64);
    b[at..at + 4].copy_from_slice(&(v as u32).to_le_bytes());
    Some(format!("Parquet footer length {real} -> {v}"))
}

/// One number or string of a JSON file replaced by a value out of range.
fn json_structure(g: &mut Gen, b: &mut Vec<u8>) -> Option<String> {
    let text = String::from_utf8(b.clone()).ok()?;
    let mut v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let mut leaves = Vec::new();
    fn walk(v: &serde_json::Value, path: String, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(m) => m.iter().for_each(|(k, x)| walk(x, format!("{path}/{}", k.replace('~', "~0").replace('/', "~1")), out)),
            serde_json::Value::Array(a) => a.iter().enumerate().take(8).for_each(|(i, x)| walk(x, format!("{path}/{i}"), out)),
            _ => out.push(path),
        }
    }
    walk(&v, String::new(), &mut leaves);
    let leaf = leaves.get(g.below(leaves.len()))?.clone();
    let bad = [serde_json::json!(u64::MAX), serde_json::json!(-1), serde_json::json!(1e308), serde_json::json!("\u{e9}\u{1F600}"), serde_json::json!("x".repeat(100_000)), serde_json::Value::Null, serde_json::json!([])][g.below(7)].clone();
    *v.pointer_mut(&leaf)? = bad.clone();
    *b = serde_json::to_vec(&v).ok()?;
    Some(format!("JSON {leaf} -> {}", bad.to_string().chars().take(24).collect::<String>()))
}

/// Runs pbrl-data with a time box; `(exit code, stderr)`.
fn run_boxed(args: &[&std::ffi::OsStr], what: &str) -> (Option<i32>, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_pbrl-data")).current_dir(root()).args(args).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    // drained while it runs: a long message must not fill the pipe and stall the child
    let mut stderr = child.stderr.take().unwrap();
    let drain = std::thread::spawn(move || {
        let mut err = Vec::new();
        use std::io::Read;
        let _ = stderr.read_to_end(&mut err);
        String::from_utf8_lossy(&err).into_owned()
    });
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            use std::os::unix::process::ExitStatusExt;
            let mut err = drain.join().unwrap();
            if let Some(sig) = status.signal() {
                err.push_str(&format!("[killed by signal {sig}]"));
            }
            return (status.code(), err);
        }
        if t0.elapsed() > TIME_BOX {
            let _ = child.kill();
            panic!("{what}: no answer within {TIME_BOX:?} (hang)");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The checks of one command on one mutant.
fn check(code: Option<i32>, stderr: &str, names: &[String], what: &str) {
    assert!(!stderr.contains("panicked"), "{what}: panic: {stderr}");
    match code {
        Some(0) => {}
        Some(1) => {
            let lines: Vec<&str> = stderr.lines().collect();
            assert_eq!(lines.len(), 1, "{what}: expected one line, got: {stderr:?}");
            let line = lines[0];
            assert!(line.starts_with("pbrl-data: error: "), "{what}: {line}");
            assert!(line.chars().all(|c| !c.is_control()), "{what}: unprintable bytes in {line:?}");
            assert!(line.chars().count() <= 2000, "{what}: {} characters of error", line.chars().count());
            assert!(names.iter().any(|n| line.contains(n.as_str())), "{what}: error names none of {names:?}: {line}");
        }
        other => panic!("{what}: exit {other:?}: {stderr}"),
    }
}

/// Mutates `inner` (a file of `input`, or `input` itself) MUTANTS times; each mutant is
/// inspected and converted (to a Parquet store, or to MCAP for a Parquet store's files).
fn survive(input: &Path, inner: &Path, g: &mut Gen, tally: &mut [usize; 2], kind: Kind) {
    let rel = inner.strip_prefix(input).unwrap_or(Path::new("")).to_path_buf();
    for m in 0..mutants() {
        let dir = tmp();
        let copy = dir.path().join(input.file_name().unwrap());
        copy_tree(input, &copy);
        let target = if rel.as_os_str().is_empty() { copy.clone() } else { copy.join(&rel) };
        let mut bytes = std::fs::read(&target).unwrap();
        let how = match kind {
            Kind::Bytes => mutate(g, &mut bytes),
            Kind::Structure => match mutate_structure(g, &target.file_name().unwrap().to_string_lossy(), &mut bytes) {
                Some(how) => how,
                None => return, // no structure known for this file: its byte mutants suffice
            },
        };
        std::fs::write(&target, &bytes).unwrap();
        // PBRL_MUTANT_KEEP=DIR: every mutant is also written to DIR (to replay a failure by hand)
        if let Some(keep) = std::env::var_os("PBRL_MUTANT_KEEP") {
            let name = inner.strip_prefix(root()).unwrap_or(inner).to_string_lossy().replace('/', "_");
            let kept = Path::new(&keep).join(format!("{name}.{}{m}", ["bytes", "structure"][kind as usize]));
            std::fs::create_dir_all(&keep).unwrap();
            std::fs::write(kept, &bytes).unwrap();
        }
        let what = |cmd: &str| format!("{cmd} {} mutant {m} ({how})", inner.strip_prefix(root()).unwrap_or(inner).display());
        let names = vec![copy.file_name().unwrap().to_string_lossy().into_owned(), target.file_name().unwrap().to_string_lossy().into_owned()];
        let (code, err) = run_boxed(&["inspect".as_ref(), copy.as_os_str()], &what("inspect"));
        check(code, &err, &names, &what("inspect"));
        tally[usize::from(code == Some(1))] += 1;
        if copy.extension().is_some_and(|e| e == "parquet") && !copy.is_dir() {
            continue; // a preference set: inspected, not converted
        }
        let out_dir = dir.path().join("out");
        std::fs::create_dir(&out_dir).unwrap();
        let out = out_dir.join(if copy.is_dir() && copy.join("manifest.json").exists() { "store.mcap" } else { "store" });
        let (code, err) = run_boxed(&["convert".as_ref(), copy.as_os_str(), "-o".as_ref(), out.as_os_str(), "-q".as_ref()], &what("convert"));
        check(code, &err, &names, &what("convert"));
        tally[usize::from(code == Some(1))] += 1;
        let left: Vec<_> = std::fs::read_dir(&out_dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        if code == Some(0) {
            assert_eq!(left, vec![out.file_name().unwrap().to_owned()], "{}: {left:?}", what("convert"));
        } else {
            assert!(left.is_empty(), "{}: left behind {left:?}", what("convert"));
        }
    }
}

fn files_under(p: &Path) -> Vec<PathBuf> {
    if p.is_dir() {
        let mut v: Vec<PathBuf> = std::fs::read_dir(p).unwrap().flat_map(|e| files_under(&e.unwrap().path())).collect();
        v.sort();
        v
    } else {
        vec![p.to_path_buf()]
    }
}

#[test]
fn every_reader_survives_seeded_mutants() {
    let seed = std::env::var("PBRL_MUTANT_SEED").ok().and_then(|v| v.parse::<u64>().ok()).unwrap_or(0x9E37_79B9_7F4A_7C15);
    let mut g = Gen(seed.max(1)); // xorshift's state must not be 0
    let mut tally = [0usize; 2];
    let mut inputs: Vec<PathBuf> = ["lire", "ipl", "d4rl", "mcap", "robot"].iter().flat_map(|d| files_under(&fixture(d))).filter(|f| f.extension().is_none_or(|e| e != "json")).collect();
    inputs.sort();
    for f in &inputs {
        survive(f, f, &mut g, &mut tally, Kind::Bytes);
        survive(f, f, &mut g, &mut tally, Kind::Structure);
    }
    // the fixtures that once made a reader panic
    for f in [fixture("bad/ipl_dtype_utf8.npz"), fixture("bad/ipl_descr_utf8.npz")] {
        survive(&f, &f, &mut g, &mut tally, Kind::Structure);
    }
    // Minari: every file of the dataset directory
    let minari = fixture("minari/pendulum-random-v0");
    for f in files_under(&minari) {
        survive(&minari, &f, &mut g, &mut tally, Kind::Bytes);
        survive(&minari, &f, &mut g, &mut tally, Kind::Structure);
    }
    // Our own stores (each file of a Parquet store, an MCAP store) and a preference set.
    let d = tmp();
    let (store, mcap, prefs) = (d.path().join("store"), d.path().join("store.mcap"), d.path().join("prefs.parquet"));
    ok(&[&"convert", &fixture("lire/np2_p4_ends_seed0.pkl"), &"-o", &store, &"-q"]);
    ok(&[&"convert", &store, &"-o", &mcap, &"-q"]);
    ok(&[&"pairs", &store, &"-n", &"20", &"--segment-len", &"5", &"-o", &prefs, &"-q"]);
    for f in files_under(&store) {
        survive(&store, &f, &mut g, &mut tally, Kind::Bytes);
        survive(&store, &f, &mut g, &mut tally, Kind::Structure);
    }
    for f in [&mcap, &prefs] {
        survive(f, f, &mut g, &mut tally, Kind::Bytes);
        survive(f, f, &mut g, &mut tally, Kind::Structure);
    }
    // The mutants must bite: most of them are refused (the rest hit bytes no reader needs,
    // e.g. padding or a float's low bits, and are read as they are).
    eprintln!("mutants: {} commands succeeded, {} refused in one line", tally[0], tally[1]);
    assert!(tally[1] * 2 > tally[0] + tally[1], "only {} of {} mutant reads failed", tally[1], tally[0] + tally[1]);
}
