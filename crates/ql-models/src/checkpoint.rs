//! Checkpoints: a directory holding the weights, the model's `config.json`, the training state
//! and, for Stage I, the tokenizer mode, stamped with a format version.
//!
//! ```text
//! DIR/checkpoint.json   format version, model kind, tokenizer mode, step, seed, loss log
//! DIR/config.json       the model configuration (burn `Config` JSON)
//! DIR/train.json        the training configuration
//! DIR/model.bpk         weights (burnpack)
//! DIR/optimizer.bpk     AdamW moments, so training resumes exactly
//! ```
//!
//! A checkpoint is written into a temporary sibling directory and renamed into place, so an
//! interrupted save leaves the previous checkpoint whole. It is read from a directory or, as
//! [`CheckpointFiles::Memory`], from the same files held in memory (a model compiled into a
//! program with `include_bytes!`).

use std::borrow::Cow;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use ql_token::{Layout, Vocab};

use crate::ModelError;

/// The checkpoint format this build writes and reads. Bump it whenever a module's parameters,
/// a config field or this layout changes.
pub const FORMAT_VERSION: u32 = 1;

/// What a checkpoint holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// Stage I: [`AnchorModel`](crate::AnchorModel).
    Anchors,
    /// Stage II: [`LinkModel`](crate::LinkModel).
    Links,
}

/// The tokenizer mode a Stage I model was trained with.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TokenizerMode {
    /// ql-token layout name (`single_separate`, ...).
    pub layout: String,
    /// Axis-aware coordinate ids.
    pub axis_aware: bool,
}

impl TokenizerMode {
    /// The mode of `vocab`.
    pub fn of(vocab: Vocab) -> Self {
        Self { layout: vocab.layout.name().to_owned(), axis_aware: vocab.axis_aware }
    }

    /// The vocabulary, or `None` for an unknown layout name.
    pub fn vocab(&self) -> Option<Vocab> {
        Layout::from_name(&self.layout).map(|layout| Vocab { layout, axis_aware: self.axis_aware })
    }
}

/// One logged training step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Step index (0-based).
    pub step: usize,
    /// The step's loss.
    pub loss: f64,
    /// Learning rate used.
    pub lr: f64,
    /// Tokens (Stage I) or pairs (Stage II) in the step.
    pub items: usize,
    /// Wall seconds of the step.
    pub seconds: f64,
}

/// `checkpoint.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// [`FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// What the weights are.
    pub kind: ModelKind,
    /// The tokenizer mode (Stage I only).
    pub tokenizer: Option<TokenizerMode>,
    /// Steps trained.
    pub step: usize,
    /// The training seed.
    pub seed: u64,
    /// Every step's record.
    pub log: Vec<StepRecord>,
}

/// The version-only view read first, so a checkpoint of another format is reported as such
/// even when the rest of its metadata no longer parses.
#[derive(Deserialize)]
struct VersionOnly {
    format_version: u32,
}

/// Where a checkpoint's files are read from.
#[derive(Clone, Copy, Debug)]
pub enum CheckpointFiles<'a> {
    /// A checkpoint directory.
    Dir(&'a Path),
    /// The files of a checkpoint directory held in memory, by file name (`checkpoint.json`,
    /// `config.json`, `model.bpk`, ...). `label` stands for the directory in messages.
    Memory {
        /// What errors call the checkpoint, as they would its directory.
        label: &'a Path,
        /// `(file name, contents)`.
        files: &'a [(&'a str, &'a [u8])],
    },
}

impl<'a> CheckpointFiles<'a> {
    /// The path that names file `name` of this checkpoint in messages.
    pub fn path(&self, name: &str) -> PathBuf {
        match self {
            Self::Dir(dir) => dir.join(name),
            Self::Memory { label, .. } => label.join(name),
        }
    }

    /// The contents of file `name`.
    ///
    /// # Errors
    /// [`ModelError::Io`] naming the file when it cannot be read or is not among the files
    /// held in memory.
    pub fn read(&self, name: &str) -> Result<Cow<'a, [u8]>, ModelError> {
        match *self {
            Self::Dir(_) => fs::read(self.path(name)).map(Cow::Owned).map_err(|e| ModelError::io(self.path(name), e)),
            Self::Memory { files, .. } => match files.iter().find(|(n, _)| *n == name) {
                Some((_, bytes)) => Ok(Cow::Borrowed(*bytes)),
                None => Err(ModelError::io(self.path(name), std::io::Error::new(std::io::ErrorKind::NotFound, "not among the checkpoint's files in memory"))),
            },
        }
    }
}

/// Reads and checks `DIR/checkpoint.json`.
///
/// # Errors
/// [`ModelError::FormatVersion`] for another format version (the message says how to
/// regenerate the checkpoint), [`ModelError::Io`] or [`ModelError::Checkpoint`] otherwise.
pub fn read_meta(dir: &Path, kind: ModelKind) -> Result<CheckpointMeta, ModelError> {
    read_meta_in(CheckpointFiles::Dir(dir), kind)
}

/// [`read_meta`] for a checkpoint's files wherever they are.
///
/// # Errors
/// As [`read_meta`].
pub fn read_meta_in(files: CheckpointFiles<'_>, kind: ModelKind) -> Result<CheckpointMeta, ModelError> {
    let path = files.path("checkpoint.json");
    let bytes = files.read("checkpoint.json")?;
    let bad = |message: String| ModelError::Checkpoint { path: path.clone(), message };
    let text = std::str::from_utf8(&bytes).map_err(|e| bad(format!("not UTF-8: {e}")))?;
    let version: VersionOnly = serde_json::from_str(text).map_err(|e| bad(format!("not a checkpoint: {e}")))?;
    if version.format_version != FORMAT_VERSION {
        return Err(ModelError::FormatVersion { path, found: version.format_version, expected: FORMAT_VERSION });
    }
    let meta: CheckpointMeta = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
    if meta.kind != kind {
        return Err(bad(format!("holds a {:?} model, not a {kind:?} model", meta.kind)));
    }
    Ok(meta)
}

/// Writes a checkpoint directory atomically: `write` fills a temporary sibling directory, which
/// then replaces `dir`.
///
/// # Errors
/// [`ModelError::Io`] naming the file that failed; the previous checkpoint stays in place.
pub fn write_atomically(dir: &Path, write: impl FnOnce(&Path) -> Result<(), ModelError>) -> Result<(), ModelError> {
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "checkpoint".into());
    let parent = dir.parent().map(Path::to_path_buf).filter(|p| !p.as_os_str().is_empty()).unwrap_or_else(|| PathBuf::from("."));
    fs::create_dir_all(&parent).map_err(|e| ModelError::io(&parent, e))?;
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    let old = parent.join(format!(".{name}.old-{}", std::process::id()));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(|e| ModelError::io(&tmp, e))?;
    }
    fs::create_dir(&tmp).map_err(|e| ModelError::io(&tmp, e))?;
    if let Err(e) = write(&tmp) {
        let _ = fs::remove_dir_all(&tmp);
        return Err(e);
    }
    let had_old = dir.exists();
    if had_old {
        fs::rename(dir, &old).map_err(|e| ModelError::io(dir, e))?;
    }
    fs::rename(&tmp, dir).map_err(|e| ModelError::io(dir, e))?;
    if had_old {
        fs::remove_dir_all(&old).map_err(|e| ModelError::io(&old, e))?;
    }
    Ok(())
}

/// Writes `value` as pretty JSON to `path`.
pub(crate) fn write_json(path: &Path, value: &impl Serialize) -> Result<(), ModelError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| ModelError::Checkpoint { path: path.to_owned(), message: e.to_string() })?;
    fs::write(path, text + "\n").map_err(|e| ModelError::io(path, e))
}

/// Maps a burn record error on `path` to a [`ModelError::Checkpoint`].
pub(crate) fn record_error(path: &Path, e: impl std::fmt::Display) -> ModelError {
    ModelError::Checkpoint { path: path.to_owned(), message: e.to_string() }
}
