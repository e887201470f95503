//! The one error type of the crate.
//!
//! Every variant displays as a single line that starts with the file it is about (and the
//! line number for text formats), so a user can go straight to the problem: messages are
//! shown as they are, without a cause chain.

use std::path::{Path, PathBuf};

/// Why a log or result file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The operating system refused to open, read or write the file.
    #[error("{}: {message}", .path.display())]
    Io {
        path: PathBuf,
        message: String,
        kind: std::io::ErrorKind,
    },
    /// A text format is malformed at `line` (1-based).
    #[error("{}:{line}: {message}", .path.display())]
    Line {
        path: PathBuf,
        line: usize,
        message: String,
    },
    /// A binary format, a directory or the content as a whole is malformed, unsupported or
    /// ambiguous (e.g. several scan topics and none chosen).
    #[error("{}: {message}", .path.display())]
    Format { path: PathBuf, message: String },
}

/// Keeps messages on one line even when they embed text from elsewhere (OS or crate errors).
fn one_line(message: impl Into<String>) -> String {
    let m: String = message.into();
    if m.contains(['\n', '\r']) {
        m.split(['\n', '\r'])
            .filter(|s| !s.trim().is_empty())
            .collect::<Vec<_>>()
            .join(" ")
    } else {
        m
    }
}

impl IoError {
    pub fn io(path: &Path, err: &std::io::Error) -> Self {
        IoError::Io {
            path: path.to_path_buf(),
            message: one_line(err.to_string()),
            kind: err.kind(),
        }
    }

    pub fn line(path: &Path, line: usize, message: impl Into<String>) -> Self {
        IoError::Line {
            path: path.to_path_buf(),
            line,
            message: one_line(message),
        }
    }

    pub fn format(path: &Path, message: impl Into<String>) -> Self {
        IoError::Format {
            path: path.to_path_buf(),
            message: one_line(message),
        }
    }

    /// The same error with `extra` appended to its message (still one line).
    pub(crate) fn context(self, extra: &str) -> Self {
        match self {
            IoError::Io {
                path,
                message,
                kind,
            } => IoError::Io {
                path,
                message: format!("{message} {}", one_line(extra)),
                kind,
            },
            IoError::Line {
                path,
                line,
                message,
            } => IoError::Line {
                path,
                line,
                message: format!("{message} {}", one_line(extra)),
            },
            IoError::Format { path, message } => IoError::Format {
                path,
                message: format!("{message} {}", one_line(extra)),
            },
        }
    }

    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            IoError::Io { path, .. }
            | IoError::Line { path, .. }
            | IoError::Format { path, .. } => path,
        }
    }

    /// The 1-based line number, for errors in text formats.
    pub fn line_number(&self) -> Option<usize> {
        match self {
            IoError::Line { line, .. } => Some(*line),
            _ => None,
        }
    }
}
