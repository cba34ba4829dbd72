//! Client of `tools/sim_bridge.py`: one Python process owning one environment, spoken to
//! over its stdin/stdout (the frame layout is documented in the script).
use crate::{Error, Result};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};

const OP_MAKE: u8 = 1;
const OP_RESET: u8 = 2;
const OP_STEP: u8 = 3;
const OP_EXPERT: u8 = 4;
const OP_QUIT: u8 = 5;
const OP_STATE: u8 = 6;
const OP_RENDER: u8 = 7;

/// The environment variable that sets how long a bridge may take to answer one request.
pub const TIMEOUT_VAR: &str = "PBRL_BRIDGE_TIMEOUT";

/// How long a bridge may take to start answering one request: `PBRL_BRIDGE_TIMEOUT` seconds,
/// 300 by default (a Meta-World `make` imports for a few seconds; a step or a frame takes
/// milliseconds).
pub fn reply_timeout() -> Result<std::time::Duration> {
    match std::env::var(TIMEOUT_VAR) {
        Err(_) => Ok(std::time::Duration::from_secs(300)),
        Ok(v) => match v.trim().parse::<f64>() {
            Ok(s) if s > 0.0 && s.is_finite() && s < 1e9 => Ok(std::time::Duration::from_secs_f64(s)),
            _ => Err(Error::Bridge(format!("{TIMEOUT_VAR}={v:?}: not a positive number of seconds"))),
        },
    }
}

/// Where the bridge script and its Python interpreter are.
#[derive(Debug, Clone)]
pub struct BridgeLocation {
    /// Python interpreter (a venv with metaworld).
    pub python: PathBuf,
    /// `sim_bridge.py`.
    pub script: PathBuf,
}

impl BridgeLocation {
    /// `PBRL_PYTHON` / `PBRL_TOOLS` when set; otherwise the `tools/` folder found upwards
    /// from the current directory or from the executable (a checkout's `target/release`),
    /// with its `tools/.venv/bin/python`.
    pub fn find() -> Result<BridgeLocation> {
        let tools = match std::env::var_os("PBRL_TOOLS") {
            Some(t) => PathBuf::from(t),
            None => {
                let mut starts = vec![std::env::current_dir().unwrap_or_default()];
                if let Ok(exe) = std::env::current_exe() {
                    starts.push(exe);
                }
                starts
                    .iter()
                    .flat_map(|s| s.ancestors().map(|a| a.join("tools")).collect::<Vec<_>>())
                    .find(|t| t.join("sim_bridge.py").is_file())
                    .ok_or_else(|| Error::Bridge("cannot find tools/sim_bridge.py; run from the pbrl checkout or set PBRL_TOOLS".into()))?
            }
        };
        let script = tools.join("sim_bridge.py");
        if !script.is_file() {
            return Err(Error::Bridge(format!("{} not found (PBRL_TOOLS={})", script.display(), tools.display())));
        }
        let python = match std::env::var_os("PBRL_PYTHON") {
            Some(p) => PathBuf::from(p),
            None => {
                let venv = tools.join(".venv/bin/python");
                if venv.exists() { venv } else { PathBuf::from("python3") }
            }
        };
        Ok(BridgeLocation { python, script })
    }
}

/// What the environment reports when made.
#[derive(Debug, Clone, serde::Deserialize)]
pub struct EnvInfo {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// Time limit.
    pub max_steps: usize,
    /// Tasks with a scripted expert.
    pub tasks: Vec<String>,
    /// How the simulator state of [`Bridge::state`] is applied (`mujoco-metaworld`, ...).
    #[serde(default)]
    pub state_kind: Option<String>,
    /// The parts of that state, in order, with their lengths.
    #[serde(default)]
    pub state_layout: Vec<(String, usize)>,
}

impl EnvInfo {
    /// The store contract's description of this environment's simulator state.
    pub fn sim_state(&self) -> Option<pbrl_store::SimState> {
        let dim: usize = self.state_layout.iter().map(|(_, n)| n).sum();
        match &self.state_kind {
            Some(kind) if dim > 0 => Some(pbrl_store::SimState { dim, kind: kind.clone(), layout: self.state_layout.clone() }),
            _ => None,
        }
    }
}

/// One step's outcome.
#[derive(Debug, Clone)]
pub struct StepResult {
    /// s_{t+1}.
    pub obs: Vec<f32>,
    /// r_t.
    pub reward: f32,
    /// `info["success"]`.
    pub success: bool,
    /// True terminal.
    pub terminated: bool,
    /// Time limit reached.
    pub truncated: bool,
}

/// A running bridge process with one environment.
pub struct Bridge {
    child: Child,
    stdin: BufWriter<ChildStdin>,
    stdout: BufReader<ChildStdout>,
    stderr: Arc<Mutex<String>>,
    /// The environment's widths, time limit and expert tasks.
    pub info: EnvInfo,
    buf: Vec<u8>,
    /// How long a reply may take to start ([`reply_timeout`], read once at spawn).
    timeout: std::time::Duration,
}

impl Bridge {
    /// Starts the bridge and makes `env` (e.g. `metaworld:drawer-open-v3`) with `seed`.
    pub fn spawn(loc: &BridgeLocation, env: &str, seed: u64) -> Result<Bridge> {
        Self::spawn_inner(loc, env, seed, false)
    }

    /// A bridge that renders ([`Bridge::render`]): MuJoCo on an offscreen EGL context
    /// (Mesa's software rasteriser where there is no GPU), or whatever `MUJOCO_GL` says.
    /// Its environment is for rendering only: each frame rewrites its model and state.
    pub fn spawn_renderer(loc: &BridgeLocation, env: &str) -> Result<Bridge> {
        Self::spawn_inner(loc, env, 0, true)
    }

    fn spawn_inner(loc: &BridgeLocation, env: &str, seed: u64, render: bool) -> Result<Bridge> {
        let mut cmd = Command::new(&loc.python);
        if render {
            cmd.env("MUJOCO_GL", std::env::var("MUJOCO_GL").ok().filter(|v| v != "disable").unwrap_or_else(|| "egl".into()));
        }
        cmd.arg(&loc.script).stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::piped());
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::process::CommandExt;
            // The bridge dies with the thread that started it, so that no simulator outlives
            // a process killed by a signal (whose destructors do not run). Every user keeps a
            // bridge on the thread that spawned it.
            let parent = std::process::id() as libc::pid_t;
            // SAFETY: prctl and getppid are async-signal-safe; nothing else runs between fork and exec.
            unsafe {
                cmd.pre_exec(move || {
                    if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 || libc::getppid() != parent {
                        return Err(std::io::Error::other("the process that started the bridge died"));
                    }
                    Ok(())
                });
            }
        }
        let timeout = reply_timeout()?;
        let mut child = cmd.spawn().map_err(|e| Error::Bridge(format!("cannot start {} {}: {e}", loc.python.display(), loc.script.display())))?;
        LIVE.lock().unwrap_or_else(|e| e.into_inner()).push(child.id());
        let stderr = Arc::new(Mutex::new(String::new()));
        if let Some(mut err) = child.stderr.take() {
            let sink = stderr.clone();
            std::thread::spawn(move || {
                let mut chunk = [0u8; 4096];
                while let Ok(n) = err.read(&mut chunk) {
                    if n == 0 {
                        break;
                    }
                    let mut s = sink.lock().unwrap_or_else(|e| e.into_inner());
                    s.push_str(&String::from_utf8_lossy(&chunk[..n]));
                    if s.len() > 8192 {
                        let cut = s.len() - 4096;
                        let cut = (cut..s.len()).find(|&i| s.is_char_boundary(i)).unwrap_or(s.len());
                        s.drain(..cut);
                    }
                }
            });
        }
        let stdin = BufWriter::new(child.stdin.take().expect("piped stdin"));
        let stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        let mut b = Bridge { child, stdin, stdout, stderr, info: EnvInfo { obs_dim: 0, action_dim: 0, max_steps: 0, tasks: vec![], state_kind: None, state_layout: vec![] }, buf: Vec::new(), timeout };
        let spec = serde_json::json!({ "env": env, "seed": seed }).to_string();
        let reply = b.call(OP_MAKE, spec.as_bytes())?;
        b.info = serde_json::from_slice(&reply).map_err(|e| Error::Bridge(format!("bad MAKE reply: {e}")))?;
        Ok(b)
    }

    fn died(&mut self, what: &str) -> Error {
        let status = self.child.try_wait().ok().flatten();
        let tail = self.stderr.lock().map(|s| s.trim().lines().last().unwrap_or("").to_string()).unwrap_or_default();
        Error::Bridge(format!(
            "simulator bridge {what}{}{}",
            status.map(|s| format!(" ({s})")).unwrap_or_default(),
            if tail.is_empty() { String::new() } else { format!(": {tail}") }
        ))
    }

    fn call(&mut self, op: u8, payload: &[u8]) -> Result<Vec<u8>> {
        let sent = self
            .stdin
            .write_all(&[op])
            .and_then(|_| self.stdin.write_all(&(payload.len() as u32).to_le_bytes()))
            .and_then(|_| self.stdin.write_all(payload))
            .and_then(|_| self.stdin.flush());
        if sent.is_err() {
            return Err(self.died("stopped"));
        }
        self.wait_for_reply(op)?;
        let mut head = [0u8; 5];
        if self.stdout.read_exact(&mut head).is_err() {
            return Err(self.died("exited"));
        }
        let n = u32::from_le_bytes(head[1..5].try_into().unwrap()) as usize;
        self.buf.resize(n, 0);
        if self.stdout.read_exact(&mut self.buf).is_err() {
            return Err(self.died("exited mid-reply"));
        }
        if head[0] != 0 {
            return Err(Error::Bridge(String::from_utf8_lossy(&self.buf).into_owned()));
        }
        Ok(std::mem::take(&mut self.buf))
    }

    /// Waits until the bridge's reply to `op` starts (or its stdout closes), at most
    /// [`reply_timeout`] (5 s for the goodbye of a bridge being dropped): a simulator that
    /// stops answering (a MuJoCo or driver hang) is killed and named, rather than leaving
    /// the command waiting forever.
    fn wait_for_reply(&mut self, op: u8) -> Result<()> {
        if !self.stdout.buffer().is_empty() {
            return Ok(());
        }
        let limit = if op == OP_QUIT { self.timeout.min(std::time::Duration::from_secs(5)) } else { self.timeout };
        #[cfg(unix)]
        {
            use std::os::unix::io::AsRawFd;
            let fd = self.stdout.get_ref().as_raw_fd();
            let deadline = std::time::Instant::now() + limit;
            loop {
                let left = deadline.saturating_duration_since(std::time::Instant::now());
                let mut p = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
                let ms = left.as_millis().min(i32::MAX as u128) as i32;
                // SAFETY: one valid pollfd for the duration of the call.
                let n = unsafe { libc::poll(&mut p, 1, ms) };
                if n > 0 {
                    return Ok(()); // readable, closed or failed: read_exact says which
                }
                if n < 0 && std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted {
                    continue;
                }
                if n < 0 {
                    return Ok(());
                }
                if left.is_zero() || std::time::Instant::now() >= deadline {
                    let _ = self.child.kill(); // reaped on drop, where it leaves LIVE first
                    let what = match op { OP_MAKE => "make", OP_RESET => "reset", OP_STEP => "step", OP_EXPERT => "expert", OP_STATE => "state", OP_RENDER => "render", _ => "request" };
                    return Err(Error::Bridge(format!("simulator bridge did not answer '{what}' within {} s (killed; {TIMEOUT_VAR} sets the limit)", limit.as_secs_f64())));
                }
            }
        }
        #[cfg(not(unix))]
        Ok(())
    }

    fn floats(bytes: &[u8], n: usize, what: &str) -> Result<Vec<f32>> {
        if bytes.len() < 4 * n {
            return Err(Error::Bridge(format!("{what}: reply of {} bytes, expected {}", bytes.len(), 4 * n)));
        }
        Ok(bytes[..4 * n].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect())
    }

    /// Starts an episode: the fixed layout, or one drawn from `seed` when `randomize`.
    pub fn reset(&mut self, seed: u64, randomize: bool) -> Result<Vec<f32>> {
        let mut p = seed.to_le_bytes().to_vec();
        p.push(randomize as u8);
        let r = self.call(OP_RESET, &p)?;
        Self::floats(&r, self.info.obs_dim, "reset")
    }

    /// Steps the environment.
    pub fn step(&mut self, action: &[f32]) -> Result<StepResult> {
        let p: Vec<u8> = action.iter().flat_map(|a| a.to_le_bytes()).collect();
        let r = self.call(OP_STEP, &p)?;
        let od = self.info.obs_dim;
        let obs = Self::floats(&r, od, "step")?;
        let tail = &r[4 * od..];
        if tail.len() < 7 {
            return Err(Error::Bridge("step: short reply".into()));
        }
        Ok(StepResult {
            obs,
            reward: f32::from_le_bytes(tail[..4].try_into().unwrap()),
            success: tail[4] != 0,
            terminated: tail[5] != 0,
            truncated: tail[6] != 0,
        })
    }

    /// The simulator state now (what renders this step again; layout in `info`).
    pub fn state(&mut self) -> Result<Vec<f32>> {
        let dim: usize = self.info.state_layout.iter().map(|(_, n)| n).sum();
        let r = self.call(OP_STATE, &[])?;
        if r.len() != 4 * dim {
            return Err(Error::Bridge(format!("state: reply of {} bytes, expected {}", r.len(), 4 * dim)));
        }
        Self::floats(&r, dim, "state")
    }

    /// Renders one `width`×`height` RGB frame per state (`states` holds them back to back),
    /// from `camera` (empty: the environment's default view). Rows top down, 3 bytes a pixel.
    pub fn render(&mut self, width: u32, height: u32, camera: &str, states: &[f32]) -> Result<Vec<u8>> {
        let dim: usize = self.info.state_layout.iter().map(|(_, n)| n).sum();
        if dim == 0 || states.len() % dim != 0 {
            return Err(Error::Bridge(format!("render: {} state values are not whole states of {dim}", states.len())));
        }
        let count = states.len() / dim;
        let mut p = Vec::with_capacity(14 + camera.len() + 4 * states.len());
        p.extend_from_slice(&width.to_le_bytes());
        p.extend_from_slice(&height.to_le_bytes());
        p.extend_from_slice(&(count as u32).to_le_bytes());
        p.extend_from_slice(&(camera.len() as u16).to_le_bytes());
        p.extend_from_slice(camera.as_bytes());
        p.extend(states.iter().flat_map(|v| v.to_le_bytes()));
        let r = self.call(OP_RENDER, &p)?;
        let want = count * width as usize * height as usize * 3;
        if r.len() != want {
            return Err(Error::Bridge(format!("render: reply of {} bytes, expected {want}", r.len())));
        }
        Ok(r)
    }

    /// The scripted expert of `task` acting on the current observation.
    pub fn expert_action(&mut self, task: &str) -> Result<Vec<f32>> {
        let r = self.call(OP_EXPERT, task.as_bytes())?;
        Self::floats(&r, self.info.action_dim, "expert")
    }
}

impl Bridge {
    /// The bridge's process id (for [`kill_bridge`] from another thread).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        let _ = self.call(OP_QUIT, &[]);
        // forgotten before it is reaped, so that kill_all never signals a reused PID
        LIVE.lock().unwrap_or_else(|e| e.into_inner()).retain(|&p| p != self.child.id());
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The bridge processes of this process that are not yet reaped.
static LIVE: Mutex<Vec<u32>> = Mutex::new(Vec::new());

/// Kills bridge `pid` of this process (SIGKILL), if it is still one: what a thread that
/// cancels work does to a worker blocked in a call, whose reply then fails at once.
pub fn kill_bridge(pid: u32) {
    let live = LIVE.lock().unwrap_or_else(|e| e.into_inner());
    if live.contains(&pid) {
        #[cfg(unix)]
        // SAFETY: kill(2) on a child of ours that is not yet reaped (LIVE holds it until then).
        unsafe {
            libc::kill(pid as libc::pid_t, libc::SIGKILL);
        }
    }
}

/// Kills every bridge of this process: for an interrupt handler, before the process exits
/// (destructors do not run then).
pub fn kill_all() {
    let live = LIVE.lock().unwrap_or_else(|e| e.into_inner()).clone();
    for pid in live {
        kill_bridge(pid);
    }
}

/// Whether a path looks like the bridge (for error messages).
pub fn describe(loc: &BridgeLocation) -> String {
    format!("{} {}", loc.python.display(), Path::new(&loc.script).display())
}
