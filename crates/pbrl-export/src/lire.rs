//! LiRE / Choi et al. replay buffers: a pickle (protocol 4, no frames) of a dict of numpy
//! arrays `observations (N, obs_dim)`, `actions (N, action_dim)`, `next_observations
//! (N, obs_dim)`, `rewards (N,)`, `dones (N,)` (float32, 1 at a true termination: what a TD
//! learner masks with `1 - done`), `timeouts (N,)` (float32, 1 at any other episode end) and,
//! where the store has them, `success (N,)` (bool). Arrays are reconstructed through
//! `numpy.core.multiarray._reconstruct`, which numpy 1.x and 2.x both load.
//!
//! The pickle is streamed: each array's header, then its bytes episode by episode, one pass
//! over the store per array, so memory is one episode whatever the size.
use crate::{ends_unflagged, Error, ExportFormat, ExportSummary, Pass, Result};
use pbrl_store::Episode;
use std::io::{BufWriter, Write};
use std::path::Path;

/// Element types written.
#[derive(Clone, Copy)]
enum Dtype {
    F4,
    Bool,
}

impl Dtype {
    fn size(self) -> usize {
        match self {
            Dtype::F4 => 4,
            Dtype::Bool => 1,
        }
    }
}

/// One array of the dict: its key, row width (`None` for a 1-D array), type, and how an
/// episode's values are appended.
struct Column {
    key: &'static str,
    width: Option<usize>,
    dtype: Dtype,
    bytes: fn(&Episode, &mut Vec<u8>),
}

fn f32s(values: &[f32], out: &mut Vec<u8>) {
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

fn flags(values: impl Iterator<Item = bool>, out: &mut Vec<u8>) {
    out.extend(values.map(|b| b as u8));
}

fn flag_f32s(values: impl Iterator<Item = bool>, out: &mut Vec<u8>) {
    for b in values {
        out.extend_from_slice(&(if b { 1.0f32 } else { 0.0 }).to_le_bytes());
    }
}

/// Episode ends that are not terminations: truncations, and ends with neither flag.
fn timeouts(ep: &Episode) -> impl Iterator<Item = bool> + '_ {
    let last = ep.len() - 1;
    let unflagged = ends_unflagged(ep);
    ep.truncated.iter().enumerate().map(move |(t, &x)| x || (unflagged && t == last))
}

/// Pickle opcodes used.
mod op {
    pub const PROTO: u8 = 0x80;
    pub const EMPTY_DICT: u8 = b'}';
    pub const MARK: u8 = b'(';
    pub const SETITEMS: u8 = b'u';
    pub const STOP: u8 = b'.';
    pub const GLOBAL: u8 = b'c';
    pub const BININT: u8 = b'J';
    pub const BININT1: u8 = b'K';
    pub const LONG1: u8 = 0x8a;
    pub const TUPLE: u8 = b't';
    pub const TUPLE1: u8 = 0x85;
    pub const TUPLE2: u8 = 0x86;
    pub const TUPLE3: u8 = 0x87;
    pub const REDUCE: u8 = b'R';
    pub const BUILD: u8 = b'b';
    pub const NONE: u8 = b'N';
    pub const NEWTRUE: u8 = 0x88;
    pub const NEWFALSE: u8 = 0x89;
    pub const SHORT_BINUNICODE: u8 = 0x8c;
    pub const SHORT_BINBYTES: u8 = b'C';
    pub const BINBYTES: u8 = b'B';
    pub const BINBYTES8: u8 = 0x8e;
}

fn short_str(out: &mut Vec<u8>, s: &str) {
    out.push(op::SHORT_BINUNICODE);
    out.push(s.len() as u8);
    out.extend_from_slice(s.as_bytes());
}

fn int(out: &mut Vec<u8>, v: u64) {
    if v < 256 {
        out.extend_from_slice(&[op::BININT1, v as u8]);
    } else if v <= i32::MAX as u64 {
        out.push(op::BININT);
        out.extend_from_slice(&(v as i32).to_le_bytes());
    } else {
        // LONG1: little-endian two's complement; nine bytes always hold a u64 as positive.
        out.extend_from_slice(&[op::LONG1, 9]);
        out.extend_from_slice(&v.to_le_bytes());
        out.push(0);
    }
}

/// Everything of `numpy.core.multiarray._reconstruct(ndarray, (0,), b'b')` + BUILD up to
/// the data's length prefix; the caller then writes `data_len` bytes, then [`array_tail`].
fn array_head(out: &mut Vec<u8>, shape: &[u64], dtype: Dtype, data_len: u64) {
    out.push(op::GLOBAL);
    out.extend_from_slice(b"numpy.core.multiarray\n_reconstruct\n");
    out.push(op::GLOBAL);
    out.extend_from_slice(b"numpy\nndarray\n");
    int(out, 0);
    out.push(op::TUPLE1);
    out.extend_from_slice(&[op::SHORT_BINBYTES, 1, b'b']);
    out.push(op::TUPLE3);
    out.push(op::REDUCE);
    // BUILD state: (version 1, shape, dtype, fortran order, data).
    out.push(op::MARK);
    int(out, 1);
    for &d in shape {
        int(out, d);
    }
    out.push(if shape.len() == 1 { op::TUPLE1 } else { op::TUPLE2 });
    out.push(op::GLOBAL);
    out.extend_from_slice(b"numpy\ndtype\n");
    let (code, order) = match dtype {
        Dtype::F4 => ("f4", "<"),
        Dtype::Bool => ("b1", "|"),
    };
    short_str(out, code);
    out.extend_from_slice(&[op::NEWFALSE, op::NEWTRUE, op::TUPLE3, op::REDUCE]);
    // dtype state: (3, byte order, subarray, names, fields, elsize, alignment, flags).
    out.push(op::MARK);
    int(out, 3);
    short_str(out, order);
    out.extend_from_slice(&[op::NONE, op::NONE, op::NONE]);
    for _ in 0..2 {
        out.push(op::BININT);
        out.extend_from_slice(&(-1i32).to_le_bytes());
    }
    int(out, 0);
    out.extend_from_slice(&[op::TUPLE, op::BUILD, op::NEWFALSE]);
    if data_len <= u32::MAX as u64 {
        out.push(op::BINBYTES);
        out.extend_from_slice(&(data_len as u32).to_le_bytes());
    } else {
        out.push(op::BINBYTES8);
        out.extend_from_slice(&data_len.to_le_bytes());
    }
}

fn array_tail(out: &mut Vec<u8>) {
    out.extend_from_slice(&[op::TUPLE, op::BUILD]);
}

pub(crate) fn write(pass: &mut Pass<'_>, tmp: &Path, has_success: bool) -> Result<ExportSummary> {
    let m = pass.manifest().clone();
    let (n, od, ad) = (m.transitions, m.obs_dim, m.action_dim);
    let mut columns = vec![
        Column { key: "observations", width: Some(od), dtype: Dtype::F4, bytes: |e, o| f32s(&e.obs, o) },
        Column { key: "actions", width: Some(ad), dtype: Dtype::F4, bytes: |e, o| f32s(&e.action, o) },
        Column { key: "next_observations", width: Some(od), dtype: Dtype::F4, bytes: |e, o| f32s(&e.next_obs, o) },
        Column { key: "rewards", width: None, dtype: Dtype::F4, bytes: |e, o| f32s(&e.reward, o) },
        Column { key: "dones", width: None, dtype: Dtype::F4, bytes: |e, o| flag_f32s(e.terminated.iter().copied(), o) },
        Column { key: "timeouts", width: None, dtype: Dtype::F4, bytes: |e, o| flag_f32s(timeouts(e), o) },
    ];
    if has_success {
        columns.push(Column { key: "success", width: None, dtype: Dtype::Bool, bytes: |e, o| flags(e.success.as_deref().unwrap_or(&vec![false; e.len()]).iter().copied(), o) });
    }
    let file = std::fs::File::create(tmp).map_err(|e| Error::write(tmp, e))?;
    let mut w = BufWriter::with_capacity(1 << 20, file);
    let io = |e: std::io::Error| Error::write(tmp, e);
    let mut buf = Vec::with_capacity(1 << 16);
    buf.extend_from_slice(&[op::PROTO, 4, op::EMPTY_DICT, op::MARK]);
    let (mut episodes, mut unflagged, mut unknown_success) = (0u64, 0u64, 0u64);
    for (k, col) in columns.iter().enumerate() {
        short_str(&mut buf, col.key);
        let shape: Vec<u64> = match col.width {
            Some(wd) => vec![n, wd as u64],
            None => vec![n],
        };
        let data_len = shape.iter().product::<u64>() * col.dtype.size() as u64;
        array_head(&mut buf, &shape, col.dtype, data_len);
        w.write_all(&buf).map_err(io)?;
        buf.clear();
        let mut written = 0u64;
        pass.each(|ep| {
            (col.bytes)(ep, &mut buf);
            written += buf.len() as u64;
            if k == 0 {
                episodes += 1;
                unflagged += u64::from(ends_unflagged(ep));
                unknown_success += u64::from(has_success && ep.success.is_none());
            }
            w.write_all(&buf).map_err(io)?;
            buf.clear();
            Ok(())
        })?;
        if written != data_len {
            return Err(Error::write(tmp, format!("'{}': the store yielded {written} bytes, its manifest's {n} transitions make {data_len}", col.key)));
        }
        array_tail(&mut buf);
    }
    buf.extend_from_slice(&[op::SETITEMS, op::STOP]);
    w.write_all(&buf).map_err(io)?;
    w.into_inner().map_err(|e| Error::write(tmp, e.error()))?.sync_all().map_err(io)?;
    let mut dropped = vec!["episode sources and ids (the buffer is one flat set of arrays)".to_string()];
    if unflagged > 0 {
        dropped.push(format!("{unflagged} episodes ended with neither flag and were given a timeout at their last step"));
    }
    if unknown_success > 0 {
        dropped.push(format!("{unknown_success} episodes without success flags written as never successful"));
    }
    Ok(ExportSummary { format: ExportFormat::LirePickle.name(), path: String::new(), episodes, transitions: n, success: has_success, dropped })
}
