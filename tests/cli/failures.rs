//! No command hangs: every failure of a collection ends `collect` within seconds, with one
//! line on stderr naming the cause, nothing at the output path and no simulator bridge left
//! running. Each case runs under a time box, so a hang fails the test instead of the suite.
//!
//! Most cases use a stand-in bridge (`FAKE_BRIDGE`, the protocol of `tools/sim_bridge.py`
//! with a 3-value observation and 5-step episodes) that fails in a chosen way in its second
//! episode; one kills a real Meta-World bridge by its PID, one interrupts the command.
use crate::util::*;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Time box of one command: a collection that fails must end well within it.
const TIME_BOX: Duration = Duration::from_secs(60);

/// The bridge protocol with a tiny environment; `FAKE_MODE` picks how its second episode
/// fails: `nan` (a NaN reward: the store writer refuses it), `error` (an error reply),
/// `exit` (the process exits mid-episode), `start` (exits before answering MAKE), `ok`.
const FAKE_BRIDGE: &str = r#"
import json, os, struct, sys
inp, out = sys.stdin.buffer, sys.stdout.buffer
mode = os.environ.get("FAKE_MODE", "ok")
if mode == "start":
    sys.stderr.write("fake bridge: cannot start\n"); sys.exit(4)
def reply(status, payload):
    out.write(struct.pack("<BI", status, len(payload))); out.write(payload); out.flush()
resets = steps = 0
while True:
    head = inp.read(5)
    if len(head) < 5:
        sys.exit(0)
    op, n = struct.unpack("<BI", head)
    payload = inp.read(n)
    if op == 1:
        reply(0, json.dumps({"obs_dim": 3, "action_dim": 2, "max_steps": 5, "tasks": ["drawer-open-v3", "reach-v3"]}).encode())
    elif op == 2:
        resets += 1; steps = 0
        reply(0, struct.pack("<3f", 0.0, 0.0, 0.0))
    elif op == 3:
        steps += 1
        bad = resets == 2 and steps == 3
        if bad and mode == "error":
            reply(1, b"fake bridge: step failed"); continue
        if bad and mode == "exit":
            sys.exit(9)
        if bad and mode == "hang":
            import time; time.sleep(3600)
        r = float("nan") if bad and mode == "nan" else 0.5
        reply(0, struct.pack("<3ffBBB", float(steps), 0.0, 0.0, r, 0, 0, int(steps == 5)))
    elif op == 4:
        reply(0, struct.pack("<2f", 0.1, -0.1))
    elif op == 5:
        reply(0, b""); sys.exit(0)
"#;

/// PIDs whose parent is `pid` (from /proc).
fn children_of(pid: u32) -> Vec<u32> {
    let mut v = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else { continue };
        // "pid (comm) S ppid ...": the fields after the last ')'
        let rest = stat.rsplit_once(')').map(|(_, r)| r.split_whitespace().collect::<Vec<_>>()).unwrap_or_default();
        if rest.get(1).and_then(|s| s.parse::<u32>().ok()) == Some(pid) {
            v.push(p);
        }
    }
    v
}

/// Whether `pid` runs (exists and is not a zombie).
fn runs(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !matches!(s.rsplit_once(')').and_then(|(_, r)| r.trim_start().chars().next()), Some('Z') | Some('X')))
}

struct Ended {
    code: Option<i32>,
    stderr: String,
    bridges: Vec<u32>,
    secs: f64,
}

/// Waits for `child` within the time box, calling `during` with its bridge PIDs as they
/// appear (until it returns true); records every bridge seen.
fn wait_boxed(mut child: Child, what: &str, mut during: impl FnMut(&[u32], f64) -> bool) -> Ended {
    let t0 = Instant::now();
    let mut bridges: Vec<u32> = Vec::new();
    let mut acted = false;
    loop {
        for p in children_of(child.id()) {
            if !bridges.contains(&p) {
                bridges.push(p);
            }
        }
        if !acted {
            acted = during(&bridges, t0.elapsed().as_secs_f64());
        }
        if let Some(status) = child.try_wait().unwrap() {
            let mut stderr = String::new();
            use std::io::Read;
            child.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
            return Ended { code: status.code(), stderr, bridges, secs: t0.elapsed().as_secs_f64() };
        }
        if t0.elapsed() > TIME_BOX {
            let _ = child.kill();
            for &p in &bridges {
                let _ = Command::new("kill").args(["-9", &p.to_string()]).status();
            }
            panic!("{what}: no answer within {TIME_BOX:?} (hang); bridges {bridges:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn collect_cmd(out: &Path, episodes: &str, tools: Option<(&Path, &str)>) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pbrl-data"));
    c.current_dir(root())
        .args(["collect", "--env", "metaworld:drawer-open-v3", "--recipe", "medium-expert", "--episodes", episodes, "--workers", "2", "--seed", "3", "-o"])
        .arg(out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if let Some((dir, mode)) = tools {
        c.env("PBRL_TOOLS", dir).env("PBRL_PYTHON", "python3").env("FAKE_MODE", mode);
    }
    c
}

/// The checks every failed collection must pass: exit `code`, one line naming `want`,
/// nothing at (or beside) the output, no bridge running.
fn assert_failed_cleanly(e: &Ended, out: &Path, code: i32, want: &str, what: &str) {
    assert_eq!(e.code, Some(code), "{what}: {}", e.stderr);
    let lines: Vec<&str> = e.stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{what}: expected one line, got {:?}", e.stderr);
    assert!(lines[0].contains(want), "{what}: expected '{want}' in {:?}", lines[0]);
    assert!(!out.exists(), "{what}: {} left behind", out.display());
    if let Some(parent) = out.parent().filter(|p| p.is_dir()) {
        let left: Vec<_> = std::fs::read_dir(parent).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(left.is_empty(), "{what}: left behind {left:?}");
    }
    // the bridges were killed and reaped before the command returned (or died with it)
    std::thread::sleep(Duration::from_millis(200));
    let running: Vec<u32> = e.bridges.iter().copied().filter(|&p| runs(p)).collect();
    assert!(running.is_empty(), "{what}: bridges still running: {running:?}");
}

fn fake_tools(dir: &Path) -> std::path::PathBuf {
    let tools = dir.join("tools");
    std::fs::create_dir_all(&tools).unwrap();
    std::fs::write(tools.join("sim_bridge.py"), FAKE_BRIDGE).unwrap();
    tools
}

#[test]
fn a_failing_bridge_or_writer_ends_the_collection_at_once() {
    let dir = tmp();
    let tools = fake_tools(dir.path());
    // the stand-in works: 40 episodes of 5 steps
    let out_dir = dir.path().join("ok");
    std::fs::create_dir(&out_dir).unwrap();
    let good = out_dir.join("store");
    let e = wait_boxed(collect_cmd(&good, "40", Some((&tools, "ok"))).spawn().unwrap(), "ok", |_, _| false);
    assert_eq!(e.code, Some(0), "{}", e.stderr);
    assert!(good.join("manifest.json").is_file());
    // 200 episodes: far more than the channel holds, so workers would block on a full
    // channel if the receiver outlived the failure
    for (mode, want) in [
        ("nan", "non-finite"),
        ("error", "fake bridge: step failed"),
        ("exit", "simulator bridge exited"),
        ("start", "fake bridge: cannot start"),
    ] {
        let out_dir = dir.path().join(mode);
        std::fs::create_dir(&out_dir).unwrap();
        let out = out_dir.join("store");
        let e = wait_boxed(collect_cmd(&out, "200", Some((&tools, mode))).spawn().unwrap(), mode, |_, _| false);
        assert_failed_cleanly(&e, &out, 1, want, mode);
        assert!(e.secs < 20.0, "{mode}: took {:.1} s", e.secs);
    }
}

/// A simulator that stops answering (alive, silent) is killed after PBRL_BRIDGE_TIMEOUT and
/// named in one line; the collection ends cleanly instead of waiting forever. A limit that is
/// not a positive number of seconds is refused, naming the variable.
#[test]
fn a_silent_bridge_is_killed_after_the_reply_timeout() {
    let dir = tmp();
    let tools = fake_tools(dir.path());
    let out_dir = dir.path().join("hang");
    std::fs::create_dir(&out_dir).unwrap();
    let out = out_dir.join("store");
    let mut c = collect_cmd(&out, "200", Some((&tools, "hang")));
    c.env("PBRL_BRIDGE_TIMEOUT", "2");
    let e = wait_boxed(c.spawn().unwrap(), "hang", |_, _| false);
    assert_failed_cleanly(&e, &out, 1, "simulator bridge did not answer 'step' within 2 s", "hang");
    assert!(e.secs < 20.0, "hang: took {:.1} s", e.secs);
    for bad in ["0", "-3", "soon", "inf"] {
        let mut c = collect_cmd(&out, "4", Some((&tools, "ok")));
        c.env("PBRL_BRIDGE_TIMEOUT", bad);
        let e = wait_boxed(c.spawn().unwrap(), bad, |_, _| false);
        assert_failed_cleanly(&e, &out, 1, "PBRL_BRIDGE_TIMEOUT", bad);
    }
}

#[test]
fn output_paths_that_cannot_be_written_are_refused_before_any_bridge_starts() {
    let dir = tmp();
    let tools = fake_tools(dir.path());
    let missing = dir.path().join("nonexist/sub/store");
    let e = wait_boxed(collect_cmd(&missing, "4", Some((&tools, "ok"))).spawn().unwrap(), "missing parent", |_, _| false);
    assert_failed_cleanly(&e, &missing, 1, "output directory", "missing parent");
    assert!(e.stderr.contains("does not exist") && e.stderr.contains("nonexist/sub"), "{}", e.stderr);
    assert!(e.bridges.is_empty(), "no bridge should start: {:?}", e.bridges);
    assert!(!dir.path().join("nonexist").exists(), "no parent created");
    // an unwritable directory: mode 0555, or (as root, whom modes do not stop) /sys
    let ro = dir.path().join("ro");
    std::fs::create_dir(&ro).unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o555)).unwrap();
    let probe_ok = std::fs::write(ro.join("probe"), b"").is_ok();
    let unwritable = if probe_ok { let _ = std::fs::remove_file(ro.join("probe")); Path::new("/sys/pbrl-store").to_path_buf() } else { ro.join("store") };
    let e = wait_boxed(collect_cmd(&unwritable, "4", Some((&tools, "ok"))).spawn().unwrap(), "unwritable", |_, _| false);
    assert_eq!(e.code, Some(1), "{}", e.stderr);
    assert!(e.stderr.contains("cannot write in output directory") && e.stderr.lines().count() == 1, "{}", e.stderr);
    assert!(e.bridges.is_empty(), "no bridge should start: {:?}", e.bridges);
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o755)).unwrap();
    // the same rule in the other writing commands of this binary
    let store = dir.path().join("ok-store");
    ok(&[&"convert", &fixture("lire/np2_p4_ends_seed0.pkl"), &"-o", &store, &"-q"]);
    for args in [
        vec!["convert".to_string(), fixture("lire/np2_p4_ends_seed0.pkl").display().to_string(), "-o".into()],
        vec!["pairs".into(), store.display().to_string(), "-n".into(), "4".into(), "--segment-len".into(), "5".into(), "-o".into()],
        vec!["filter".into(), store.display().to_string(), "--where".into(), "true".into(), "-o".into()],
        vec!["query".into(), store.display().to_string(), "SELECT * FROM episodes".into(), "-o".into()],
    ] {
        let out = missing.with_extension("parquet");
        let mut a: Vec<&dyn AsRef<std::ffi::OsStr>> = args.iter().map(|s| s as &dyn AsRef<std::ffi::OsStr>).collect();
        a.push(&out);
        let r = pbrl_data(&a);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains("output directory") && err.contains("does not exist") && err.lines().count() == 1, "{args:?}: {err}");
    }
    assert!(!dir.path().join("nonexist").exists());
}

#[test]
fn a_real_bridge_killed_mid_collection_or_an_interrupt_ends_it() {
    let dir = tmp();
    for (case, signal, code, want) in [("killed", "-9", 1, "simulator bridge"), ("interrupted", "-INT", 130, "interrupted")] {
        let out_dir = dir.path().join(case);
        std::fs::create_dir(&out_dir).unwrap();
        let out = out_dir.join("store");
        let child = collect_cmd(&out, "60", None).spawn().unwrap();
        let pid = child.id();
        let mut target = 0u32;
        let e = wait_boxed(child, case, |bridges, secs| {
            // two bridges up and stepping for a second: kill one, or interrupt the command
            if bridges.len() < 2 || secs < 3.0 {
                return false;
            }
            target = if signal == "-9" { bridges[0] } else { pid };
            Command::new("kill").args([signal, &target.to_string()]).status().unwrap();
            true
        });
        assert!(target != 0, "{case}: the bridges never started: {}", e.stderr);
        assert_failed_cleanly(&e, &out, code, want, case);
        assert_eq!(e.bridges.len(), 2, "{case}: {:?}", e.bridges);
    }
}
