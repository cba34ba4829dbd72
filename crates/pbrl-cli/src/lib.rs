//! What the `pbrl` and `pbrl-data` binaries share, so that both behave the same:
//!
//! * [`outln!`]: stdout that ends the process quietly when it is a closed pipe (`| head`),
//!   and [`errln!`]: stderr that never panics;
//! * [`start`]: parsing the flags (usage errors exit 2) and the interrupt handler (Ctrl-C
//!   kills the simulator bridges, removes partial outputs and exits 130);
//! * [`finish`]: an error as the one line `BINARY: error: outer: inner: …`, exit 1;
//! * [`bar`]: a progress bar on stderr, hidden with `--quiet` or `--json`;
//! * [`peak_rss_bytes`] for the `--json` summaries.
use clap::Parser;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::process::ExitCode;

/// `println!` that ends the process quietly (exit 0) when stdout is a closed pipe (`| head`),
/// where `println!` would panic; SIGPIPE stays ignored, as the simulator bridge's pipes need.
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if writeln!(std::io::stdout(), $($arg)*).is_err() {
            $crate::stdout_closed();
        }
    }};
}

/// `eprintln!` that never panics: a note or a log line on a closed stderr (`2>&1 | head`, a
/// runner that died) is dropped, where `eprintln!` would panic. What a process prints about
/// its own end must not be what ends it.
#[macro_export]
macro_rules! errln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

/// What [`outln!`] does when stdout is gone: removes partial outputs and exits 0.
pub fn stdout_closed() -> ! {
    pbrl_store::remove_pending_outputs();
    pbrl_sim::bridge::kill_all();
    exit_now(0)
}

/// Ends the process at once, without the C and C++ exit handlers: libtorch's static
/// destructors must not run while another thread still computes (an interrupted SAC
/// collection once printed a panic from a tensor op that outlived them).
fn exit_now(code: i32) -> ! {
    use std::io::Write as _;
    let _ = std::io::stderr().flush();
    // SAFETY: _exit(2) ends the process; nothing runs after it.
    unsafe { libc::_exit(code) }
}

/// Parses the command line of `binary` and installs the interrupt handler. `Err` holds the
/// exit code of a usage error (2) or of `--help`/`--version` (0), already printed.
pub fn start<C: Parser>(binary: &'static str) -> Result<C, ExitCode> {
    let cli = C::try_parse().map_err(|e| {
        let code = if e.use_stderr() { 2 } else { 0 };
        let _ = e.print();
        ExitCode::from(code)
    })?;
    let _ = ctrlc::set_handler(move || {
        // destructors do not run on exit: stop the simulators and remove what was half written
        pbrl_sim::bridge::kill_all();
        pbrl_store::remove_pending_outputs();
        // not eprintln!, which panics when stderr is a closed pipe (a runner that died with
        // this process's stderr): the panic ended this handler's thread and left the process
        // running with SIGINT and SIGTERM caught and no one to act on them
        errln!("{binary}: interrupted; partial output removed");
        exit_now(130);
    });
    Ok(cli)
}

/// The exit code of a command's result: 0, or 1 with its error printed as one line. A closed
/// stdout is a success (the reader had what it wanted).
pub fn finish(binary: &str, result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            errln!("{binary}: error: {}", bounded(&pbrl_store::one_line(e.chain()), MAX_ERROR_CHARS));
            ExitCode::from(1)
        }
    }
}

/// Longest error line printed: a message that quotes text from a corrupt file (a library's
/// parse error quoting a 100 000-character string) keeps its start and its end.
pub const MAX_ERROR_CHARS: usize = 1200;

/// `line` cut to at most `max` characters by dropping its middle (start and end say the
/// most: which file, and what the parser expected).
pub fn bounded(line: &str, max: usize) -> String {
    let n = line.chars().count();
    if n <= max {
        return line.to_string();
    }
    let keep = max.saturating_sub(40) / 2;
    let head: String = line.chars().take(keep).collect();
    let tail: String = line.chars().skip(n - keep).collect();
    format!("{head} … ({} characters left out) … {tail}", n - 2 * keep)
}

#[cfg(test)]
mod tests {
    #[test]
    fn long_lines_keep_their_start_and_end() {
        assert_eq!(super::bounded("short", 10), "short");
        let long = format!("store/manifest.json: invalid type: string \"{}\", expected usize at line 1", "x".repeat(5000));
        let b = super::bounded(&long, 200);
        assert!(b.chars().count() <= 200 + 40, "{}", b.len());
        assert!(b.starts_with("store/manifest.json: invalid type") && b.ends_with("expected usize at line 1"), "{b}");
        assert!(b.contains("characters left out"), "{b}");
        let wide = "é".repeat(3000); // cut on characters, not bytes
        assert!(super::bounded(&wide, 100).starts_with("éé"));
    }
}

fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.downcast_ref::<std::io::Error>().is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe))
}

/// A progress bar of `len` steps on stderr with `template` (indicatif's syntax), drawn at most
/// 5 times a second; hidden when `hidden` (`--quiet`, `--json`) and when stderr is not a
/// terminal.
pub fn bar(len: u64, template: &str, hidden: bool) -> ProgressBar {
    let bar = ProgressBar::new(len).with_style(ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()).progress_chars("=> "));
    bar.set_draw_target(if hidden { ProgressDrawTarget::hidden() } else { ProgressDrawTarget::stderr_with_hz(5) });
    bar
}

/// Peak resident set size of this process (VmHWM), where the OS reports it.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: u64 = status.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// [`peak_rss_bytes`] plus the largest peak of the children this process has waited for
/// (`getrusage(RUSAGE_CHILDREN)`): for a command whose reading ran in a child (an HDF5
/// input), an upper bound of what the two held at once.
pub fn peak_rss_with_children_bytes() -> Option<u64> {
    let own = peak_rss_bytes()?;
    // SAFETY: getrusage writes one rusage into the zeroed struct it is given.
    let children_kb = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        if libc::getrusage(libc::RUSAGE_CHILDREN, &mut u) == 0 { u.ru_maxrss.max(0) as u64 } else { 0 }
    };
    Some(own + children_kb * 1024)
}
