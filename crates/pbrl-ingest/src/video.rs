//! Frames of a video file (a LeRobot dataset's MP4 camera features), decoded by an `ffmpeg`
//! process into one JPEG per frame.
//!
//! No video decoder is linked into pbrl: AV1 (LeRobot's default), H.264 and HEVC decoders
//! are large C libraries, and every robot machine already has an `ffmpeg`. The process is
//! `ffmpeg -i FILE -map 0:v:0 -fps_mode passthrough -vf format=rgb24,format=yuvj444p -f
//! image2pipe -c:v mjpeg -q:v 2 -`: every decoded frame of the first video stream, in
//! presentation order, none dropped or duplicated (ffmpeg ≥ 5.1 for `-fps_mode`), turned into
//! RGB as PyAV's `to_ndarray("rgb24")` (LeRobot's decoder) does, then re-encoded as a JPEG
//! without chroma subsampling at quality 2 (of 31). Measured on the 32×24 test video: a mean
//! absolute difference from PyAV's frame of at most 1.8 levels of 255, where the default
//! path (the video's YUV straight to 4:2:0 JPEG) gave 3.2 with a green bias of 2 levels. Its standard output is
//! read one JPEG at a time, so memory is one frame, however long the video.
//!
//! Which `ffmpeg`: the one `PBRL_FFMPEG` names (an error if it does not run), else `ffmpeg`
//! on `PATH` (none: the caller leaves the video out and says so).
use crate::{Error, Result};
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};

/// The environment variable naming the `ffmpeg` to run.
pub const FFMPEG_ENV: &str = "PBRL_FFMPEG";

/// The `ffmpeg` to decode with: `PBRL_FFMPEG` (which must run), else `ffmpeg` on `PATH`
/// where there is one that runs, else `None`.
pub fn find_ffmpeg() -> std::result::Result<Option<PathBuf>, String> {
    let runs = |p: &Path| Command::new(p).arg("-version").stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success());
    if let Some(p) = std::env::var_os(FFMPEG_ENV).filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        return if runs(&p) { Ok(Some(p)) } else { Err(format!("{FFMPEG_ENV}={} does not run as ffmpeg (`{} -version` failed)", p.display(), p.display())) };
    }
    let p = PathBuf::from("ffmpeg");
    Ok(runs(&p).then_some(p))
}

/// The frames of one video file, in order.
pub struct VideoFrames {
    path: PathBuf,
    child: Child,
    out: BufReader<ChildStdout>,
    errors: Option<std::thread::JoinHandle<String>>,
    next: u64,
}

impl VideoFrames {
    /// Starts decoding `video` with `ffmpeg`.
    pub fn open(ffmpeg: &Path, video: &Path) -> Result<VideoFrames> {
        if !video.is_file() {
            return Err(Error::format(video, "no such video file (info.json's video_path and the episode's chunk and file index name it)"));
        }
        let mut child = Command::new(ffmpeg)
            .args(["-v", "error", "-nostdin", "-i"])
            .arg(video)
            .args(["-map", "0:v:0", "-fps_mode", "passthrough", "-vf", "format=rgb24,format=yuvj444p", "-f", "image2pipe", "-c:v", "mjpeg", "-q:v", "2", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| Error::format(video, format!("cannot start {}: {e}", ffmpeg.display())))?;
        let out = BufReader::with_capacity(1 << 16, child.stdout.take().expect("piped"));
        // drained beside the frames, so that a chatty ffmpeg never blocks on a full pipe
        let mut stderr = child.stderr.take().expect("piped");
        let errors = std::thread::spawn(move || {
            let mut text = Vec::new();
            let mut buf = [0u8; 4096];
            while let Ok(n) = stderr.read(&mut buf) {
                if n == 0 {
                    break;
                }
                if text.len() < 4096 {
                    text.extend_from_slice(&buf[..n]);
                }
            }
            String::from_utf8_lossy(&text).into_owned()
        });
        Ok(VideoFrames { path: video.to_path_buf(), child, out, errors: Some(errors), next: 0 })
    }

    /// The file being decoded.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The index of the frame the next [`VideoFrames::frame`] returns.
    pub fn position(&self) -> u64 {
        self.next
    }

    /// The next frame as JPEG bytes; `None` at the end of the video.
    pub fn frame(&mut self) -> Result<Option<Vec<u8>>> {
        match read_jpeg(&mut self.out) {
            Ok(Some(jpeg)) => {
                self.next += 1;
                Ok(Some(jpeg))
            }
            Ok(None) => {
                let status = self.child.wait().map_err(|e| Error::io(&self.path, e))?;
                let errors = self.errors.take().and_then(|h| h.join().ok()).unwrap_or_default();
                if !status.success() {
                    let first = errors.lines().find(|l| !l.trim().is_empty()).unwrap_or("no message");
                    return Err(Error::format(&self.path, format!("ffmpeg could not decode it after {} frames: {}", self.next, first.trim())));
                }
                Ok(None)
            }
            Err(e) => Err(Error::format(&self.path, format!("ffmpeg's frame {} is not a JPEG: {e}", self.next))),
        }
    }

    /// Skips frames until [`VideoFrames::position`] is `k`; false where the video ends first.
    pub fn skip_to(&mut self, k: u64) -> Result<bool> {
        while self.next < k {
            if self.frame()?.is_none() {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

impl Drop for VideoFrames {
    fn drop(&mut self) {
        // frames left unread: stop the decoder rather than wait for it
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One JPEG (SOI to EOI) from a stream of concatenated JPEGs; `None` at a clean end.
/// Markers are walked by their lengths; inside entropy-coded data a 0xFF is followed by 0x00
/// (a stuffed byte) or a restart marker, so the first other marker ends it.
fn read_jpeg(r: &mut impl BufRead) -> std::io::Result<Option<Vec<u8>>> {
    let bad = |what: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, what.to_string());
    if r.fill_buf()?.is_empty() {
        return Ok(None);
    }
    let mut jpeg = Vec::with_capacity(1 << 14);
    let byte = |r: &mut dyn BufRead| -> std::io::Result<u8> {
        let mut b = [0u8];
        r.read_exact(&mut b).map_err(|e| if e.kind() == std::io::ErrorKind::UnexpectedEof { bad("cut short") } else { e })?;
        Ok(b[0])
    };
    if (byte(r)?, byte(r)?) != (0xFF, 0xD8) {
        return Err(bad("no start-of-image marker"));
    }
    jpeg.extend_from_slice(&[0xFF, 0xD8]);
    let mut pending: Option<u8> = None;
    loop {
        let code = match pending.take() {
            Some(c) => c,
            None => {
                if byte(r)? != 0xFF {
                    return Err(bad("a segment does not start with a marker"));
                }
                let mut c = byte(r)?;
                while c == 0xFF {
                    c = byte(r)?; // fill bytes
                }
                c
            }
        };
        jpeg.extend_from_slice(&[0xFF, code]);
        match code {
            0xD9 => return Ok(Some(jpeg)),
            0x01 | 0xD0..=0xD7 => continue,
            _ => {}
        }
        let (hi, lo) = (byte(r)?, byte(r)?);
        let len = u16::from_be_bytes([hi, lo]) as usize;
        if len < 2 {
            return Err(bad("a segment length below 2"));
        }
        jpeg.extend_from_slice(&[hi, lo]);
        let start = jpeg.len();
        jpeg.resize(start + len - 2, 0);
        r.read_exact(&mut jpeg[start..]).map_err(|e| if e.kind() == std::io::ErrorKind::UnexpectedEof { bad("cut short") } else { e })?;
        if code == 0xDA {
            // entropy-coded data up to the next marker that is not a stuffed byte or a restart
            loop {
                let b = byte(r)?;
                if b != 0xFF {
                    jpeg.push(b);
                    continue;
                }
                let mut c = byte(r)?;
                while c == 0xFF {
                    c = byte(r)?;
                }
                if c == 0x00 || (0xD0..=0xD7).contains(&c) {
                    jpeg.extend_from_slice(&[0xFF, c]);
                    continue;
                }
                pending = Some(c);
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::read_jpeg;

    /// A minimal marker walk: SOI, an APP0 of 4 bytes, SOS with data holding a stuffed 0xFF
    /// and a restart marker, EOI; twice in a row, then a cut one.
    #[test]
    fn jpegs_are_split_at_their_end_markers() {
        let one: Vec<u8> = vec![0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x04, 0xAA, 0xBB, 0xFF, 0xDA, 0x00, 0x03, 0x01, 0x12, 0xFF, 0x00, 0x34, 0xFF, 0xD3, 0x56, 0xFF, 0xD9];
        let mut stream = one.clone();
        stream.extend_from_slice(&one);
        stream.extend_from_slice(&one[..10]);
        let mut r = std::io::Cursor::new(stream);
        assert_eq!(read_jpeg(&mut r).unwrap().as_deref(), Some(&one[..]));
        assert_eq!(read_jpeg(&mut r).unwrap().as_deref(), Some(&one[..]));
        assert!(read_jpeg(&mut r).unwrap_err().to_string().contains("cut short"));
        assert_eq!(read_jpeg(&mut std::io::Cursor::new(Vec::new())).unwrap(), None);
        assert!(read_jpeg(&mut std::io::Cursor::new(vec![0x89, 0x50])).unwrap_err().to_string().contains("start-of-image"));
    }
}
