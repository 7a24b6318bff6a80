//! Errors in graph files: every one names the file and, where it has one, the
//! place (line, column and byte span, so the CLI can draw a caret).

use std::ops::Range;
use std::path::PathBuf;
use std::sync::Arc;

/// What is wrong, grouped by cause.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GraphErrorKind {
    /// Not valid RON.
    Syntax,
    /// A `format:` this version does not read.
    Version,
    /// A node kind that does not exist.
    UnknownKind,
    /// A field a node kind does not have.
    UnknownField,
    /// A field a node kind requires.
    MissingField,
    /// Any other shape error (wrong value type for a field, …).
    Shape,
    /// An input naming a node that does not exist.
    MissingInput,
    /// An input whose node produces another type of value.
    TypeMismatch,
    /// Nodes that depend on each other.
    Cycle,
    /// A parameter out of range.
    Parameter,
    /// An Export path outside the output directory.
    ExportPath,
    /// A file could not be read or written: the graph, a file a node reads,
    /// an output (permissions, a missing file, a full disk).
    Io,
    /// A node failed while computing or writing, on what it was given.
    Node,
    /// The build was cancelled by a newer change (watch mode).
    Superseded,
    /// A value the build needs is another shard's and not in the cache yet
    /// (a sharded build's final build run too early, or a stored value that
    /// went bad since and whose patches are not all there).
    Incomplete,
}

/// An error in a graph file.
#[derive(Debug, Clone)]
pub struct GraphError {
    pub kind: GraphErrorKind,
    pub file: PathBuf,
    /// The graph file's text, for rendering the span.
    pub source_text: Arc<str>,
    /// Byte span in `source_text`.
    pub span: Option<Range<usize>>,
    pub message: String,
    pub help: Option<String>,
}

impl GraphError {
    /// 1-based line and column of the span's start.
    pub fn line_col(&self) -> Option<(usize, usize)> {
        let start = self.span.as_ref()?.start.min(self.source_text.len());
        let before = &self.source_text[..start];
        let line = before.matches('\n').count() + 1;
        let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        Some((line, col))
    }
}

impl GraphError {
    /// `FILE:LINE:COL: message`, without the help.
    pub fn headline(&self) -> String {
        let (file, message) = (
            crate::error::shown(&self.file),
            crate::error::excerpt(&self.message),
        );
        match self.line_col() {
            Some((l, c)) => format!("{file}:{l}:{c}: {message}"),
            None => format!("{file}: {message}"),
        }
    }
}

impl std::fmt::Display for GraphError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.headline())?;
        if let Some(h) = &self.help {
            write!(f, " ({h})")?;
        }
        Ok(())
    }
}

impl std::error::Error for GraphError {}

/// Byte offset of a 1-based (line, column) position, columns in characters.
pub fn offset_of(text: &str, line: usize, col: usize) -> usize {
    let mut off = 0;
    for (i, l) in text.split_inclusive('\n').enumerate() {
        if i + 1 == line {
            return off
                + l.char_indices()
                    .nth(col.saturating_sub(1))
                    .map_or(l.len(), |(b, _)| b);
        }
        off += l.len();
    }
    text.len()
}

/// The candidate closest to `word` by edit distance, when it is close enough
/// to be a likely typo.
pub fn did_you_mean<'a>(word: &str, candidates: &[&'a str]) -> Option<&'a str> {
    let lw = word.to_lowercase();
    candidates
        .iter()
        .map(|c| (levenshtein(&lw, &c.to_lowercase()), *c))
        .filter(|(d, c)| *d <= (c.len().max(word.len()) / 3).max(2))
        .min_by_key(|(d, _)| *d)
        .map(|(_, c)| c)
}

fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            cur[j + 1] = (prev[j] + (ca != *cb) as usize)
                .min(prev[j + 1] + 1)
                .min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suggestions_and_offsets() {
        assert_eq!(
            did_you_mean("Resampel", &["Load", "Resample"]),
            Some("Resample")
        );
        assert_eq!(did_you_mean("Frobnicate", &["Load", "Resample"]), None);
        assert_eq!(offset_of("ab\ncdé\nf", 2, 3), 5);
        assert_eq!(offset_of("ab\ncdé\nf", 3, 1), 8);
    }
}
