//! The HDF5 readers in a child process, so that a damaged file cannot take the program down.
//!
//! D4RL files and Minari datasets are read by the HDF5 C library (`libhdf5`, through
//! `hdf5-metno`), which trusts the file's internal addresses and sizes: a mutation search
//! over the fixtures (`tests/cli/mutation.rs`, `PBRL_MUTANT_SEED=7`) found a Minari file one
//! flipped bit away from the original on which libhdf5 1.10.8 dereferences a wild pointer
//! (SIGSEGV, no message; a death by signal runs no destructor, so a temporary output being
//! written would stay behind). A signal handler cannot
//! recover from that, so a binary that reads such files calls [`serve_reader_or_isolate`]
//! first in `main`: from then on [`crate::open_source`] runs each HDF5 reader in a child,
//! the same executable started again with [`READER_ENV`] set, and receives its episodes
//! through a pipe. A crash of the child is then an error like any other (one line naming
//! the file, exit 1, the temporary removed), as a video is decoded by an `ffmpeg` process
//! ([`crate::video`]) for the same reason.
//!
//! The child reads one block and one episode at a time and blocks on the pipe while the
//! parent writes, so memory stays what it is in process (peak RSS 67 MB for either process
//! converting a 300k-step, 100 MB D4RL file, 98 MB in one process before). The copy through
//! the pipe costs time: that conversion took 0.63 s against 0.47 s in process (median of
//! five each, 2026-12-25, the machine's other jobs paused); a 1 MiB pipe instead of Linux's
//! 64 KiB did not change it. The pipe carries frames, each a tag
//! byte and its body, little-endian:
//!
//! | tag | body |
//! |---|---|
//! | `H` | the opened source: JSON `{obs_dim, action_dim, env}` |
//! | `E` | one episode (ids from 0; the parent adds the first id) |
//! | `D` | the stream's end: JSON [`SourceInfo`] |
//! | `X` | the reader's error: JSON `{kind, path, message}` |
//!
//! Library users that do not call [`serve_reader_or_isolate`] (the crate's own tests, a
//! program embedding pbrl-ingest) read in process, as before.
use crate::{Episode, Error, Format, IngestOptions, Result, Sink, Source, SourceInfo};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, ExitCode, Stdio};
use std::sync::{Arc, Mutex, OnceLock};

/// Set in a child's environment to the JSON request (`{format, opts}`); the path is its
/// first argument.
pub const READER_ENV: &str = "PBRL_HDF5_READER";

/// The executable that serves readers, once [`serve_reader_or_isolate`] ran.
static READER_EXE: OnceLock<PathBuf> = OnceLock::new();

/// Call first in `main`. In a reader child (started by this module), serves the request and
/// returns the exit code `main` must return; otherwise makes later HDF5 opens run in a child
/// and returns `None`.
pub fn serve_reader_or_isolate() -> Option<ExitCode> {
    if let Some(request) = std::env::var_os(READER_ENV) {
        return Some(serve(&request.to_string_lossy()));
    }
    if let Ok(exe) = std::env::current_exe() {
        let _ = READER_EXE.set(exe);
    }
    None
}

/// Whether HDF5 readers run in a child process (see [`serve_reader_or_isolate`]).
pub fn isolated() -> bool {
    READER_EXE.get().is_some()
}

#[derive(serde::Serialize, serde::Deserialize)]
struct Request {
    format: Format,
    opts: IngestOptions,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct Header {
    obs_dim: usize,
    action_dim: usize,
    env: Option<String>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct WireError {
    kind: String,
    path: PathBuf,
    message: String,
}

impl WireError {
    fn of(e: &Error) -> WireError {
        match e {
            Error::Io { path, source } => WireError { kind: "io".into(), path: path.clone(), message: source.to_string() },
            Error::Format { path, message } => WireError { kind: "format".into(), path: path.clone(), message: message.clone() },
            Error::Store(s) => WireError { kind: "store".into(), path: PathBuf::new(), message: s.to_string() },
        }
    }

    fn into_error(self, input: &Path) -> Error {
        match self.kind.as_str() {
            "io" => Error::io(&self.path, std::io::Error::other(self.message)),
            "format" => Error::format(&self.path, self.message),
            _ => Error::format(input, self.message),
        }
    }
}

/// The child's side: opens the source in process, writes the frames, exits.
fn serve(request: &str) -> ExitCode {
    let Some(path) = std::env::args_os().nth(1).map(PathBuf::from) else {
        eprintln!("{READER_ENV} is set but no input path was given");
        return ExitCode::from(2);
    };
    let mut out = BufWriter::with_capacity(1 << 20, std::io::stdout().lock());
    let result = (|| -> Result<()> {
        let req: Request = serde_json::from_str(request).map_err(|e| Error::format(&path, format!("bad {READER_ENV} request: {e}")))?;
        let mut src: Box<dyn Source> = match req.format {
            Format::D4rlHdf5 => Box::new(crate::hdf5_formats::D4rlSource::open(&path, &req.opts)?),
            Format::Minari => Box::new(crate::hdf5_formats::MinariSource::open(&path, &req.opts)?),
            other => return Err(Error::format(&path, format!("{READER_ENV}: not an HDF5 format: {}", other.name()))),
        };
        let (obs_dim, action_dim) = src.dims();
        write_json(&mut out, b'H', &Header { obs_dim, action_dim, env: src.env() }).map_err(|e| Error::io(Path::new("stdout"), e))?;
        let info = src.stream(0, &mut |ep| write_episode(&mut out, &ep).map_err(|e| pbrl_store::Error::Io { path: "stdout".into(), source: e }))?;
        write_json(&mut out, b'D', &info).map_err(|e| Error::io(Path::new("stdout"), e))
    })();
    let sent = match &result {
        Ok(()) => Ok(()),
        Err(e) => write_json(&mut out, b'X', &WireError::of(e)),
    };
    match sent.and_then(|()| out.flush()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(_) => ExitCode::from(1), // the parent went away: nobody to tell
    }
}

fn write_json<W: Write, T: serde::Serialize>(w: &mut W, tag: u8, value: &T) -> std::io::Result<()> {
    let body = serde_json::to_vec(value).map_err(std::io::Error::other)?;
    w.write_all(&[tag])?;
    write_bytes(w, &body)
}

fn write_bytes<W: Write>(w: &mut W, b: &[u8]) -> std::io::Result<()> {
    w.write_all(&(b.len() as u64).to_le_bytes())?;
    w.write_all(b)
}

fn write_f32s<W: Write>(w: &mut W, v: &[f32]) -> std::io::Result<()> {
    w.write_all(&(v.len() as u64).to_le_bytes())?;
    #[cfg(target_endian = "little")]
    {
        // SAFETY: f32 has no padding and any alignment is fine for u8; on a little-endian
        // machine its bytes in memory are its little-endian encoding.
        let bytes = unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), std::mem::size_of_val(v)) };
        w.write_all(bytes)
    }
    #[cfg(not(target_endian = "little"))]
    {
        let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        w.write_all(&b)
    }
}

fn write_bools<W: Write>(w: &mut W, v: &[bool]) -> std::io::Result<()> {
    let b: Vec<u8> = v.iter().map(|&x| u8::from(x)).collect();
    write_bytes(w, &b)
}

fn write_episode<W: Write>(w: &mut W, ep: &Episode) -> std::io::Result<()> {
    w.write_all(b"E")?;
    w.write_all(&ep.episode_id.to_le_bytes())?;
    write_bytes(w, ep.source.as_bytes())?;
    w.write_all(&(ep.obs_dim as u64).to_le_bytes())?;
    w.write_all(&(ep.action_dim as u64).to_le_bytes())?;
    for v in [&ep.obs, &ep.action, &ep.reward, &ep.next_obs] {
        write_f32s(w, v)?;
    }
    write_bools(w, &ep.terminated)?;
    write_bools(w, &ep.truncated)?;
    w.write_all(&[u8::from(ep.success.is_some())])?;
    if let Some(s) = &ep.success {
        write_bools(w, s)?;
    }
    w.write_all(&[u8::from(ep.sim_state.is_some())])?;
    if let Some(s) = &ep.sim_state {
        write_f32s(w, s)?;
    }
    w.write_all(&[u8::from(ep.frames.is_some())])?;
    if let Some(frames) = &ep.frames {
        w.write_all(&(frames.len() as u64).to_le_bytes())?;
        for f in frames {
            write_bytes(w, f)?;
        }
    }
    Ok(())
}

/// Longest field the parent accepts from its child (a guard against a garbled stream, not a
/// limit on real data: 16 GiB).
const MAX_FIELD_BYTES: u64 = 1 << 34;

fn read_u64<R: Read>(r: &mut R) -> std::io::Result<u64> {
    let mut b = [0u8; 8];
    r.read_exact(&mut b)?;
    Ok(u64::from_le_bytes(b))
}

fn read_u8<R: Read>(r: &mut R) -> std::io::Result<u8> {
    let mut b = [0u8; 1];
    r.read_exact(&mut b)?;
    Ok(b[0])
}

fn read_bytes<R: Read>(r: &mut R) -> std::io::Result<Vec<u8>> {
    let n = read_u64(r)?;
    read_n(r, n)
}

fn read_n<R: Read>(r: &mut R, n: u64) -> std::io::Result<Vec<u8>> {
    if n > MAX_FIELD_BYTES {
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, format!("a field of {n} bytes")));
    }
    let mut b = vec![0u8; n as usize];
    r.read_exact(&mut b)?;
    Ok(b)
}

fn read_f32s<R: Read>(r: &mut R) -> std::io::Result<Vec<f32>> {
    let n = read_u64(r)?;
    if n.saturating_mul(4) > MAX_FIELD_BYTES {
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, format!("a field of {n} floats")));
    }
    let mut v = vec![0f32; n as usize];
    #[cfg(target_endian = "little")]
    {
        // SAFETY: as in `write_f32s`; every bit pattern is a valid f32.
        let bytes = unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr().cast::<u8>(), std::mem::size_of_val(v.as_slice())) };
        r.read_exact(bytes)?;
    }
    #[cfg(not(target_endian = "little"))]
    {
        let b = read_n(r, n * 4)?;
        for (x, c) in v.iter_mut().zip(b.chunks_exact(4)) {
            *x = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        }
    }
    Ok(v)
}

fn read_bools<R: Read>(r: &mut R) -> std::io::Result<Vec<bool>> {
    Ok(read_bytes(r)?.into_iter().map(|b| b != 0).collect())
}

fn read_episode<R: Read>(r: &mut R) -> std::io::Result<Episode> {
    let id = read_u64(r)?;
    let source = String::from_utf8_lossy(&read_bytes(r)?).into_owned();
    let (obs_dim, action_dim) = (read_u64(r)? as usize, read_u64(r)? as usize);
    let mut ep = Episode::new(id, source, obs_dim, action_dim);
    ep.obs = read_f32s(r)?;
    ep.action = read_f32s(r)?;
    ep.reward = read_f32s(r)?;
    ep.next_obs = read_f32s(r)?;
    ep.terminated = read_bools(r)?;
    ep.truncated = read_bools(r)?;
    if read_u8(r)? != 0 {
        ep.success = Some(read_bools(r)?);
    }
    if read_u8(r)? != 0 {
        ep.sim_state = Some(read_f32s(r)?);
    }
    if read_u8(r)? != 0 {
        let n = read_u64(r)?;
        let mut frames = Vec::new();
        for _ in 0..n {
            frames.push(read_bytes(r)?);
        }
        ep.frames = Some(frames);
    }
    Ok(ep)
}

fn read_json<R: Read, T: serde::de::DeserializeOwned>(r: &mut R) -> std::io::Result<T> {
    serde_json::from_slice(&read_bytes(r)?).map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))
}

/// Most of the child's standard error kept for a message (its last line is shown).
const STDERR_KEPT_BYTES: usize = 64 << 10;

/// An HDF5 input read by a child process (see the module's documentation).
pub struct ChildSource {
    path: PathBuf,
    format: Format,
    dims: (usize, usize),
    env: Option<String>,
    child: Child,
    out: BufReader<ChildStdout>,
    stderr: Arc<Mutex<Vec<u8>>>,
    stderr_thread: Option<std::thread::JoinHandle<()>>,
}

impl ChildSource {
    /// Starts the child on `path` and reads its header (the open's checks ran there).
    pub fn open(path: &Path, format: Format, opts: &IngestOptions) -> Result<ChildSource> {
        let exe = READER_EXE.get().ok_or_else(|| Error::format(path, "HDF5 readers are not isolated in this process"))?;
        let request = serde_json::to_string(&Request { format, opts: opts.clone() }).map_err(|e| Error::format(path, e.to_string()))?;
        let mut child = Command::new(exe)
            .arg(path)
            .env(READER_ENV, request)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| Error::format(path, format!("cannot start the HDF5 reader process {}: {e}", exe.display())))?;
        let out = BufReader::with_capacity(1 << 20, child.stdout.take().expect("stdout is piped"));
        let stderr = Arc::new(Mutex::new(Vec::new()));
        let stderr_thread = child.stderr.take().map(|mut err| {
            let kept = stderr.clone();
            std::thread::spawn(move || {
                let mut buf = [0u8; 4096];
                while let Ok(n) = err.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    let mut k = kept.lock().unwrap_or_else(|e| e.into_inner());
                    k.extend_from_slice(&buf[..n]);
                    if k.len() > STDERR_KEPT_BYTES {
                        let cut = k.len() - STDERR_KEPT_BYTES;
                        k.drain(..cut);
                    }
                }
            })
        });
        let mut src = ChildSource { path: path.to_path_buf(), format, dims: (0, 0), env: None, child, out, stderr, stderr_thread };
        match src.next_frame()? {
            Frame::Header(h) => {
                src.dims = (h.obs_dim, h.action_dim);
                src.env = h.env;
                Ok(src)
            }
            Frame::Error(e) => Err(e),
            _ => Err(src.garbled("a header")),
        }
    }

    fn next_frame(&mut self) -> Result<Frame> {
        let read = (|| -> std::io::Result<Frame> {
            Ok(match read_u8(&mut self.out)? {
                b'H' => Frame::Header(read_json(&mut self.out)?),
                b'E' => Frame::Episode(Box::new(read_episode(&mut self.out)?)),
                b'D' => Frame::Done(read_json(&mut self.out)?),
                b'X' => {
                    let e: WireError = read_json(&mut self.out)?;
                    Frame::Error(e.into_error(&self.path))
                }
                t => return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, format!("unknown frame tag {t}"))),
            })
        })();
        read.map_err(|e| self.died(e))
    }

    /// The error for a stream that stopped or went wrong: how the child ended.
    fn died(&mut self, read: std::io::Error) -> Error {
        if read.kind() != std::io::ErrorKind::UnexpectedEof {
            let _ = self.child.kill(); // a garbled stream: the child may still be writing
        }
        let status = self.wait_briefly();
        if let Some(t) = self.stderr_thread.take() {
            let _ = t.join();
        }
        let said = {
            let k = self.stderr.lock().unwrap_or_else(|e| e.into_inner());
            String::from_utf8_lossy(&k).lines().rev().find(|l| !l.trim().is_empty()).map(|l| format!("; it said: {}", crate::excerpt(l.trim()))).unwrap_or_default()
        };
        let how = match status {
            Ok(s) if signal_of(&s).is_some_and(|sig| [libc_sig::HUP, libc_sig::INT, libc_sig::KILL, libc_sig::TERM].contains(&sig)) => {
                format!("the HDF5 reader process was stopped ({})", signal_name(signal_of(&s).unwrap_or(0)))
            }
            Ok(s) if signal_of(&s).is_some() => {
                let what = if self.format == Format::Minari { "its data/main_data.hdf5" } else { "it" };
                format!("the HDF5 library crashed reading {what} ({}), so the file is damaged (truncated or corrupt?){said}", signal_name(signal_of(&s).unwrap_or(0)))
            }
            Ok(s) if !s.success() => format!("the HDF5 reader process failed ({s}){said}"),
            Ok(_) => format!("the HDF5 reader process ended its stream early ({read}){said}"),
            Err(e) => format!("the HDF5 reader process was lost ({e})"),
        };
        Error::format(&self.path, how)
    }

    /// The child's status once it has ended: it closed its output, so it is ending; one that
    /// has not ended 10 s later is killed (a wait must not hang the parent).
    fn wait_briefly(&mut self) -> std::io::Result<std::process::ExitStatus> {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < std::time::Duration::from_secs(10) {
            if let Some(s) = self.child.try_wait()? {
                return Ok(s);
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let _ = self.child.kill();
        self.child.wait()
    }

    fn garbled(&mut self, expected: &str) -> Error {
        let _ = self.child.kill();
        Error::format(&self.path, format!("the HDF5 reader process sent something other than {expected}"))
    }
}

/// The signal that ended the child, where the platform has signals.
fn signal_of(status: &std::process::ExitStatus) -> Option<i32> {
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        status.signal()
    }
    #[cfg(not(unix))]
    {
        let _ = status;
        None
    }
}

/// Linux's signal numbers (x86-64 and aarch64 agree on these).
mod libc_sig {
    pub const HUP: i32 = 1;
    pub const INT: i32 = 2;
    pub const KILL: i32 = 9;
    pub const TERM: i32 = 15;
}

fn signal_name(sig: i32) -> String {
    match sig {
        1 => "SIGHUP".into(),
        2 => "SIGINT".into(),
        4 => "SIGILL".into(),
        6 => "SIGABRT".into(),
        7 => "SIGBUS".into(),
        8 => "SIGFPE".into(),
        9 => "SIGKILL".into(),
        11 => "SIGSEGV".into(),
        15 => "SIGTERM".into(),
        n => format!("signal {n}"),
    }
}

enum Frame {
    Header(Header),
    Episode(Box<Episode>),
    Done(SourceInfo),
    Error(Error),
}

impl Source for ChildSource {
    fn dims(&self) -> (usize, usize) {
        self.dims
    }

    fn env(&self) -> Option<String> {
        self.env.clone()
    }

    fn format(&self) -> Format {
        self.format
    }

    fn stream(&mut self, first_episode_id: u64, sink: &mut Sink<'_>) -> Result<SourceInfo> {
        loop {
            match self.next_frame()? {
                Frame::Episode(mut ep) => {
                    ep.episode_id += first_episode_id;
                    sink(*ep)?;
                }
                Frame::Done(info) => return Ok(info),
                Frame::Error(e) => return Err(e),
                Frame::Header(_) => return Err(self.garbled("episodes")),
            }
        }
    }
}

impl Drop for ChildSource {
    fn drop(&mut self) {
        // done, failed or abandoned: the child has nothing more to say
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(t) = self.stderr_thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_episode_crosses_the_pipe_unchanged() {
        let mut ep = Episode::new(7, "médium", 2, 1);
        ep.obs = vec![1.0, -0.0, f32::MIN_POSITIVE, 3.5];
        ep.action = vec![0.25, -1.0];
        ep.reward = vec![f32::MAX, -2.0];
        ep.next_obs = vec![0.5, 0.5, 1e-40, 7.0];
        ep.terminated = vec![false, true];
        ep.truncated = vec![false, false];
        ep.success = Some(vec![true, false]);
        ep.sim_state = Some(vec![9.0; 6]);
        ep.frames = Some(vec![vec![1, 2, 3], vec![]]);
        let mut wire = Vec::new();
        write_episode(&mut wire, &ep).unwrap();
        let mut r = &wire[..];
        assert_eq!(read_u8(&mut r).unwrap(), b'E');
        let back = read_episode(&mut r).unwrap();
        assert!(r.is_empty(), "every byte read");
        assert_eq!(back, ep);
        assert_eq!(back.obs[1].to_bits(), (-0.0f32).to_bits(), "bit for bit");
        let plain = Episode::new(0, "", 3, 2);
        let mut wire = Vec::new();
        write_episode(&mut wire, &plain).unwrap();
        assert_eq!(read_episode(&mut &wire[1..]).unwrap(), plain);
    }

    #[test]
    fn a_garbled_length_is_refused_not_allocated() {
        let mut wire = Vec::new();
        wire.extend_from_slice(&u64::MAX.to_le_bytes());
        assert_eq!(read_bytes(&mut &wire[..]).unwrap_err().kind(), std::io::ErrorKind::InvalidData);
        assert_eq!(read_f32s(&mut &wire[..]).unwrap_err().kind(), std::io::ErrorKind::InvalidData);
    }

    #[test]
    fn the_readers_errors_keep_their_message() {
        let e = Error::format(Path::new("/d/x.hdf5"), "'actions' has shape [3, 4, 5]");
        let back = WireError::of(&e).into_error(Path::new("/d/x.hdf5"));
        assert_eq!(back.to_string(), e.to_string());
        let e = Error::io(Path::new("/d/y"), std::io::Error::from(std::io::ErrorKind::NotFound));
        assert_eq!(WireError::of(&e).into_error(Path::new("/d/y")).to_string(), e.to_string());
    }
}
