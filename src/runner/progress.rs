//! Progress on long work: bars on a terminal (indicatif), plain log lines otherwise.
//!
//! Log lines go to stderr at roughly every 10 % and at the end, so CI logs and pipes stay
//! readable; `--quiet` turns both off.

use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

/// How progress is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ProgressMode {
    /// Bars when stderr is a terminal, log lines when not.
    #[default]
    Auto,
    /// Log lines only.
    Lines,
    /// Nothing.
    Quiet,
}

/// One unit of long work.
pub struct Task {
    label: String,
    total: u64,
    bar: Option<ProgressBar>,
    lines: bool,
    state: Mutex<(u64, u64)>,
    start: Instant,
}

impl Task {
    /// Start a task of `total` units (0 if unknown) named `label`.
    pub fn new(mode: ProgressMode, label: &str, total: u64, unit: &str) -> Self {
        let tty = std::io::stderr().is_terminal();
        let bar = (mode == ProgressMode::Auto && tty).then(|| {
            let b = ProgressBar::new(total);
            let tmpl =
                format!("{{prefix:>16}} [{{bar:30}}] {{pos}}/{{len}} {unit} {{per_sec}} {{msg}}");
            if let Ok(style) = ProgressStyle::with_template(&tmpl) {
                b.set_style(style.progress_chars("=> "));
            }
            b.set_prefix(label.to_string());
            b
        });
        let lines = mode == ProgressMode::Lines || (mode == ProgressMode::Auto && !tty);
        Self {
            label: label.to_string(),
            total,
            bar,
            lines,
            state: Mutex::new((0, 0)),
            start: Instant::now(),
        }
    }

    /// Advance by `n` units.
    pub fn inc(&self, n: u64) {
        if let Some(b) = &self.bar {
            b.inc(n);
        }
        if self.lines
            && self.total > 0
            && let Ok(mut s) = self.state.lock()
        {
            s.0 += n;
            let decile = s.0 * 10 / self.total;
            if decile > s.1 && s.0 < self.total {
                s.1 = decile;
                eprintln!("[{}] {}/{} ({}%)", self.label, s.0, self.total, decile * 10);
            }
        }
    }

    /// Finish with a closing message.
    pub fn finish(&self, msg: &str) {
        let secs = self.start.elapsed().as_secs_f64();
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
        if self.bar.is_some() || self.lines {
            eprintln!("[{}] {msg} in {secs:.2} s", self.label);
        }
    }
}
