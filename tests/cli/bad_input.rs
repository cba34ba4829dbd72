//! Bad input: a one-line error naming the file and the problem, exit code 1 (2 for usage),
//! no panic, and nothing left behind in the output directory.
use crate::util::*;
use std::path::Path;

/// Runs a conversion expected to fail; returns its one-line error.
fn fails(input: &Path, extra: &[&str], expect: &[&str]) -> String {
    let dir = tmp();
    let out = dir.path().join("out.mcap");
    let out_dir = dir.path().join("out_store");
    let mut msg = String::new();
    for o in [&out, &out_dir] {
        let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"convert", &input, &"-o", o];
        for e in extra {
            args.push(e);
        }
        let r = pbrl_data(&args);
        let stderr = String::from_utf8_lossy(&r.stderr).into_owned();
        assert_eq!(r.status.code(), Some(1), "expected exit 1 for {}: {stderr}", input.display());
        assert!(!stderr.contains("panicked"), "panic: {stderr}");
        let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(lines.len(), 1, "expected one line, got: {stderr}");
        let line = lines[0];
        assert!(line.starts_with("pbrl-data: error: "), "{line}");
        let name = input.file_name().unwrap().to_string_lossy();
        assert!(line.contains(&*name), "error does not name the file {name}: {line}");
        for e in expect {
            assert!(line.to_lowercase().contains(&e.to_lowercase()), "error lacks '{e}': {line}");
        }
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).filter(|n| n != "input").collect();
        assert!(left.is_empty(), "left behind: {left:?}");
        msg = line.to_string();
    }
    msg
}

/// A copy of `src` in a fresh temp dir (named "input"), mutated by `f`.
fn mutated(src: &Path, f: impl FnOnce(&mut Vec<u8>)) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tmp();
    let p = dir.path().join(src.file_name().unwrap());
    let mut bytes = std::fs::read(src).unwrap();
    f(&mut bytes);
    std::fs::write(&p, bytes).unwrap();
    (dir, p)
}

#[test]
fn a_file_that_crashes_libhdf5_is_an_error_like_any_other() {
    // One flipped bit of the Minari fixture's main_data.hdf5 (byte 14983, bit 1), found by the
    // mutation search (tests/cli/mutation.rs with PBRL_MUTANT_SEED=7): libhdf5 1.10.8 follows
    // a wild pointer reading it and the process died of SIGSEGV, silently (had that happened
    // while writing, no destructor would have removed the temporary output). The HDF5 readers
    // now run in a child process.
    use sha2::Digest;
    let src = fixture("minari/pendulum-random-v0");
    let main = std::fs::read(src.join("data/main_data.hdf5")).unwrap();
    let sha: String = sha2::Sha256::digest(&main).iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(
        sha, "a30056ff04ee1de0be8bd789ff54ff246fcbc1339d3f8de2bf30c4e7d8091abe",
        "the Minari fixture was made again: find a mutant that crashes libhdf5 (PBRL_MUTANT_SEED=7 PBRL_MUTANT_KEEP=DIR, the mutation test) and put its bit here"
    );
    let dir = tmp();
    let input = dir.path().join("damaged-minari");
    copy_tree(&src, &input);
    let mut bytes = main.clone();
    bytes[14983] ^= 0b10;
    std::fs::write(input.join("data/main_data.hdf5"), &bytes).unwrap();
    let crashed = "damaged-minari: the HDF5 library crashed reading its data/main_data.hdf5 (SIGSEGV), so the file is damaged";
    fails(&input, &[], &[crashed]);
    // inspect says the same
    let r = pbrl_data(&[&"inspect", &input]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("pbrl-data: error: ") && err.contains(crashed), "{err}");
    // and the undamaged dataset still reads, through the same child process
    let r = pbrl_data(&[&"inspect", &src, &"--json"]);
    assert_eq!(r.status.code(), Some(0), "{}", String::from_utf8_lossy(&r.stderr));
}

#[test]
fn missing_file() {
    fails(Path::new("fixtures/does-not-exist.pkl"), &[], &["no such file"]);
}

#[test]
fn truncated_and_corrupt_pickles() {
    let src = fixture("lire/np2_p4_ends_seed0.pkl");
    let (_d, p) = mutated(&src, |b| b.truncate(b.len() * 6 / 10));
    fails(&p, &[], &["truncated"]);
    let (_d, p) = mutated(&src, |b| b[2..40].fill(0xfe));
    fails(&p, &["--from", "lire-pickle"], &["pickle"]);
    let (_d, p) = mutated(&src, |b| b.truncate(1));
    fails(&p, &["--from", "lire-pickle"], &["pickle"]);
}

#[test]
fn truncated_and_corrupt_npz_hdf5_mcap() {
    for (rel, cut) in [("ipl/mw_drawer_open.npz", "zip"), ("d4rl/hopper_like.hdf5", "hdf5"), ("mcap/foreign_python.mcap", "summary")] {
        let src = fixture(rel);
        let (_d, p) = mutated(&src, |b| b.truncate(b.len() / 2));
        let line = fails(&p, &[], &[]);
        assert!(line.to_lowercase().contains(cut) || line.contains("truncated"), "{line}");
    }
    // Damaged structure: the HDF5 superblock, the MCAP footer / summary offsets.
    let (_d, p) = mutated(&fixture("d4rl/hopper_like.hdf5"), |b| b[8..72].fill(0x5a));
    fails(&p, &[], &[]);
    let (_d, p) = mutated(&fixture("mcap/foreign_python.mcap"), |b| {
        let n = b.len();
        b[n - 40..n - 12].fill(0xee);
    });
    fails(&p, &[], &[]);
    // An MCAP chunk damaged in place: its CRC no longer matches.
    let (_d, p) = mutated(&fixture("mcap/foreign_python.mcap"), |b| {
        let n = b.len();
        b[n / 3..n / 3 + 32].fill(0x00);
    });
    fails(&p, &[], &[]);
    // Stored (uncompressed) npz data damaged in place: only the zip CRC-32 can tell.
    let (_d, p) = mutated(&fixture("ipl/plain_cut.npz"), |b| {
        let n = b.len();
        b[n / 2..n / 2 + 16].fill(0x41); // 0x41414141 is a finite float
    });
    fails(&p, &[], &["crc"]);
    // A deflate stream damaged in the middle: the zip directory is intact, the data is not.
    let (_d, p) = mutated(&fixture("ipl/mw_drawer_open.npz"), |b| {
        let n = b.len();
        b[n / 2..n / 2 + 200].fill(0x11);
    });
    fails(&p, &[], &[]);
}

#[test]
fn non_ascii_npy_headers_are_refused_in_one_line() {
    // the dtype code and the descr value start with a two-byte character (both once panicked)
    fails(&fixture("bad/ipl_dtype_utf8.npz"), &[], &["obs", "dtype", "not supported"]);
    fails(&fixture("bad/ipl_descr_utf8.npz"), &[], &["obs", "descr"]);
}

#[test]
fn missing_keys() {
    fails(&fixture("bad/lire_missing_actions.pkl"), &[], &["missing key 'actions'"]);
    fails(&fixture("bad/ipl_missing_done.npz"), &[], &["missing array 'done'"]);
    fails(&fixture("bad/d4rl_missing_rewards.hdf5"), &[], &["missing dataset 'rewards'"]);
    fails(&fixture("bad/lire_not_dict.pkl"), &[], &["dict"]);
}

#[test]
fn mismatched_lengths_and_dims() {
    fails(&fixture("bad/lire_mismatched.pkl"), &[], &["mismatched length"]);
    fails(&fixture("bad/ipl_mismatched.npz"), &[], &["mismatched length"]);
    fails(&fixture("bad/d4rl_mismatched.hdf5"), &[], &["mismatched length"]);
    fails(&fixture("bad/lire_dims.pkl"), &[], &["next_observations"]);
    // two inputs whose widths disagree
    let dir = tmp();
    let r = pbrl_data(&[&"convert", &fixture("lire/np2_p4_ends_seed0.pkl"), &fixture("lire/np2_p5_terminations.pkl"), &"-o", &dir.path().join("x")]);
    assert_eq!(r.status.code(), Some(1));
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(e.contains("np2_p5_terminations.pkl") && e.contains("differ"), "{e}");
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
}

#[test]
fn non_finite_values_rejected_unless_allowed() {
    let line = fails(&fixture("bad/lire_nan.pkl"), &[], &["NaN", "episode 0 step 7", "reward", "--allow-non-finite"]);
    assert!(line.contains("lire_nan.pkl"), "{line}");
    let dir = tmp();
    let out = dir.path().join("s");
    ok(&[&"convert", &fixture("bad/lire_nan.pkl"), &"-o", &out, &"--allow-non-finite"]);
    let v = py("import pyarrow.parquet as pq,sys,numpy as np\nt=pq.read_table(sys.argv[1]+'/transitions')\nr=t.column('reward').to_numpy()\nprint(int(np.isnan(r).sum()), np.flatnonzero(np.isnan(r)).tolist())", &[&out]);
    assert_eq!(v.trim(), "1 [7]");
}

#[test]
fn unknown_format_and_bad_flags() {
    let dir = tmp();
    let p = dir.path().join("notes.txt");
    std::fs::write(&p, "hello, not a dataset\n").unwrap();
    let line = fails(&p, &[], &["unknown format"]);
    assert!(line.contains("--from"), "{line}");
    let r = pbrl_data(&[&"convert", &p, &"-o", &dir.path().join("x"), &"--from", &"csv"]);
    assert_eq!(r.status.code(), Some(2), "usage errors exit 2");
    let r = pbrl_data(&[&"convert", &fixture("lire/np2_p4_ends_seed0.pkl")]);
    assert_eq!(r.status.code(), Some(2), "missing -o is a usage error");
    let r = pbrl_data(&[&"convert", &fixture("lire/np2_p4_ends_seed0.pkl"), &"-o", &dir.path().join("y"), &"--chunk-rows", &"0"]);
    assert_eq!(r.status.code(), Some(1));
    // a format given that does not match the file
    fails(&fixture("lire/np2_p4_ends_seed0.pkl"), &["--from", "d4rl-hdf5"], &["hdf5"]);
    // fixed-length fallback asked for a length that does not divide the buffer
    fails(&fixture("lire/np1_p4_fixed_length.pkl"), &["--episode-len", "7"], &["multiple of the episode length 7"]);
}

#[test]
fn existing_output_refused_unless_force() {
    let dir = tmp();
    for name in ["s", "s.mcap"] {
        let out = dir.path().join(name);
        ok(&[&"convert", &fixture("ipl/plain_cut.npz"), &"-o", &out]);
        let before = tree_or_file(&out);
        let r = pbrl_data(&[&"convert", &fixture("ipl/mw_drawer_open.npz"), &"-o", &out]);
        assert_eq!(r.status.code(), Some(1));
        assert!(String::from_utf8_lossy(&r.stderr).contains("output exists"));
        assert_eq!(tree_or_file(&out), before, "refused conversion changed the output");
        ok(&[&"convert", &fixture("ipl/mw_drawer_open.npz"), &"-o", &out, &"--force"]);
        assert_ne!(tree_or_file(&out), before);
        check_store(&[&"compare", &"--store", &out, &"--format", &"ipl-npz", &fixture("ipl/mw_drawer_open.npz")]);
    }
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(left.iter().all(|n| n == "s" || n == "s.mcap"), "{left:?}");
}

fn tree_or_file(p: &Path) -> Vec<(String, Vec<u8>)> {
    if p.is_dir() { tree_bytes(p) } else { vec![(String::new(), std::fs::read(p).unwrap())] }
}

#[test]
fn failure_midway_leaves_nothing() {
    // Same widths (5, 2); the NaN sits in the second input, after the first was written.
    let dir = tmp();
    for name in ["s", "s.mcap"] {
        let r = pbrl_data(&[&"convert", &fixture("d4rl/no_next_obs.hdf5"), &fixture("bad/lire_nan.pkl"), &"-o", &dir.path().join(name)]);
        assert_eq!(r.status.code(), Some(1));
        let e = String::from_utf8_lossy(&r.stderr);
        assert!(e.contains("lire_nan.pkl") && e.contains("NaN"), "{e}");
    }
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none(), "something was left behind");
}

#[test]
fn interrupted_run_leaves_nothing() {
    // A collection long enough to be interrupted mid-way; SIGINT (Ctrl-C) or SIGTERM (kill,
    // timeout) goes to pbrl-data, whose handler removes the partial output and its bridge
    // processes.
    // With its stderr a closed pipe (the runner that read it died), the handler's one line
    // must not panic the handler away: it once did, and the process ran on, deaf to both.
    for (signal, stderr_closed) in [("INT", false), ("TERM", false), ("TERM", true)] {
        interrupted_run_leaves_nothing_after(signal, stderr_closed);
    }
}

fn interrupted_run_leaves_nothing_after(signal: &str, stderr_closed: bool) {
    let dir = tmp();
    let out = dir.path().join("long.mcap");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pbrl-data"))
        .current_dir(root())
        .args(["-q", "collect", "--env", "metaworld:drawer-open-v3", "--recipe", "random", "--episodes", "400", "-o"])
        .arg(&out)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    if stderr_closed {
        drop(child.stderr.take());
    }
    // Wait until the writer has started (its temporary file exists), then interrupt.
    let started = std::time::Instant::now();
    while std::fs::read_dir(dir.path()).unwrap().next().is_none() {
        assert!(started.elapsed().as_secs() < 60, "collection never started");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_millis(500));
    let pid = child.id() as i32;
    assert_eq!(send_signal(signal, pid), 0);
    let t = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t.elapsed().as_secs() >= 20 {
            let _ = child.kill();
            panic!("SIG{signal} (stderr closed: {stderr_closed}) did not end the collection within 20 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    assert_eq!(status.code(), Some(130), "a run ended by SIG{signal} exits 130 (stderr closed: {stderr_closed})");
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(left.is_empty(), "left behind after SIG{signal}: {left:?}");
}

/// A signal through the `kill` command (no libc crate needed in the tests).
fn send_signal(signal: &str, pid: i32) -> i32 {
    std::process::Command::new("kill").args([&format!("-{signal}"), &pid.to_string()]).status().map(|s| s.code().unwrap_or(1)).unwrap_or(1)
}

#[test]
fn output_into_a_closed_pipe_ends_quietly() {
    // `pbrl-data inspect ... | head -1`: the reader goes away before the output is written.
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_pbrl-data"));
    c.current_dir(root()).args(["inspect", "--json"]).arg(fixture("ipl/mw_drawer_open.npz"));
    c.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
    let mut child = c.spawn().unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.code(), Some(0), "{stderr}");
}

/// h5py stores bools as an int8 enum {FALSE: 0, TRUE: 1}. A corrupt byte in it (here a 7 or
/// a 0xff in `terminals`) is a set flag, as in any integer flag dataset, never an invalid
/// Rust `bool`: read as bools, a seeded mutant of this file once made `inspect` panic inside
/// polars (a flag column 16 rows short of the episode ids).
#[test]
fn a_corrupt_byte_in_a_bool_flag_dataset_is_a_set_flag() {
    let src = fixture("d4rl/hopper_like.hdf5");
    // The fixture's terminals (tools/make_fixtures.py): 140 rows, set at 29 and 139; stored
    // contiguously, so found by their bytes.
    let mut terminals = vec![0u8; 140];
    terminals[29] = 1;
    terminals[139] = 1;
    let bytes = std::fs::read(&src).unwrap();
    let at = bytes.windows(140).position(|w| w == terminals.as_slice()).expect("the terminals' bytes in the fixture");
    for bad in [7u8, 0xff] {
        let (_d, p) = mutated(&src, |b| b[at + 10] = bad);
        let out = ok(&[&"inspect", &p, &"--json"]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        // episode 0 (rows 0..30) now ends at row 10: 11 + 19 rows, then 45, 45, 20
        assert_eq!(v["episodes"], 5, "byte {bad}: {v}");
        assert_eq!(v["terminated"], 3, "byte {bad}: {v}");
        assert_eq!(v["length"]["min"], 11, "byte {bad}: {v}");
        assert_eq!(v["transitions"], 140, "byte {bad}: {v}");
    }
}
