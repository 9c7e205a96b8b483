//! Diagnostics: one problem in a pipeline file, with its place and, where it helps, the fix.
//!
//! Validation never stops at the first problem: every check pushes into a [`Diagnostics`] list and
//! the caller prints them all, sorted by position, as `file:line:column: key.path: message`.

use std::fmt;
use std::path::{Path, PathBuf};

use crate::yaml::Pos;

/// One problem found in a pipeline file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Diagnostic {
    /// Where in the file (1-based line and column).
    pub pos: Pos,
    /// The key path, like `stages[2].patch`, or `(root)`.
    pub path: String,
    /// What is wrong, and the valid choices where there is a closed set.
    pub message: String,
}

/// Every problem found in one file, printable as a block of `file:line:col: ...` lines.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Diagnostics {
    /// The file the positions refer to.
    pub file: PathBuf,
    /// The problems, sorted by position once [`Diagnostics::sorted`] has run.
    pub items: Vec<Diagnostic>,
}

impl Diagnostics {
    /// An empty list for `file`.
    pub fn new(file: &Path) -> Self {
        Self {
            file: file.to_path_buf(),
            items: Vec::new(),
        }
    }

    /// Record one problem. A message of several lines (DataFusion's, say) is joined into one,
    /// so that every printed problem is one `file:line:col:` line.
    pub fn push(&mut self, pos: Pos, path: impl Into<String>, message: impl Into<String>) {
        let message: String = message.into();
        let message = if message.contains('\n') {
            let lines: Vec<&str> = message
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .collect();
            lines.join(" ")
        } else {
            message
        };
        self.items.push(Diagnostic {
            pos,
            path: path.into(),
            message,
        });
    }

    /// Whether nothing was found.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Sort by position and drop exact repeats, so output is stable.
    pub fn sorted(mut self) -> Self {
        self.items
            .sort_by(|a, b| (a.pos, &a.path, &a.message).cmp(&(b.pos, &b.path, &b.message)));
        self.items.dedup();
        self
    }
}

impl fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.items.len();
        writeln!(
            f,
            "{}: {} problem{} found",
            self.file.display(),
            n,
            if n == 1 { "" } else { "s" }
        )?;
        for d in &self.items {
            writeln!(
                f,
                "  {}:{}:{}: {}: {}",
                self.file.display(),
                d.pos.line,
                d.pos.col,
                d.path,
                d.message
            )?;
        }
        Ok(())
    }
}

impl std::error::Error for Diagnostics {}

/// "a, b or c" for lists of valid choices in messages.
pub fn choices<S: AsRef<str>>(items: &[S]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("`{}`", s.as_ref())).collect();
    match quoted.len() {
        0 => "(none)".to_string(),
        1 => quoted[0].clone(),
        n => format!("{} or {}", quoted[..n - 1].join(", "), quoted[n - 1]),
    }
}
