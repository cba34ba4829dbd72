use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A transitions counter on stderr; draws nothing when stderr is not a terminal or with -q.
pub fn transitions_bar(quiet: bool, total: Option<u64>) -> ProgressBar {
    let bar = match total {
        Some(n) => ProgressBar::new(n).with_style(
            ProgressStyle::with_template("{spinner} {msg} [{bar:30}] {human_pos}/{human_len} transitions ({per_sec}, {eta})")
                .expect("valid template")
                .progress_chars("=> "),
        ),
        None => ProgressBar::new_spinner().with_style(
            ProgressStyle::with_template("{spinner} {msg} {human_pos} transitions ({per_sec})").expect("valid template"),
        ),
    };
    if quiet {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    } else {
        bar.set_draw_target(ProgressDrawTarget::stderr_with_hz(10));
    }
    bar
}
