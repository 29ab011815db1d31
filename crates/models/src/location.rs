//! Where a student comes from, and the one rule that turns what a user wrote (`--checkpoint`,
//! a config's `checkpoint = "…"`, Python's `Planner(checkpoint=…)`) into it:
//!
//! 1. `embedded:NAME` is the copy of shipped checkpoint NAME compiled into the binary;
//! 2. a path that exists is that checkpoint directory (or its `checkpoint.json`), relative
//!    paths taken from the current directory;
//! 3. a shipped name, `NAME` or `checkpoints/NAME` (NAME one of ddpm, mlp, ddpm-flight,
//!    mlp-flight), that rule 2 did not find is `./checkpoints/NAME` when that folder exists,
//!    else the compiled-in copy;
//! 4. anything else is refused, naming it.
//!
//! So the shipped configs, which name `checkpoints/ddpm` and the like, plan with the files of
//! the repository when run from its root and with the compiled-in copies anywhere else, and the
//! two are the same bytes (the weights' SHA-256 is checked against `checkpoint.json` either way).

use std::borrow::Cow;
use std::path::{Component, Path, PathBuf};

use burn::tensor::Device;

use crate::checkpoint::{
    checkpoint_json_path, parse_envelope, CheckpointMeta, Student, CHECKPOINT_FILE, ENVELOPE_FILE,
};
use crate::envelope::ObservationEnvelope;
use crate::error::ModelError;
use crate::shipped::{shipped, shipped_names, ShippedCheckpoint};

/// What `embedded:NAME` starts with.
pub const EMBEDDED_PREFIX: &str = "embedded:";

/// A resolved checkpoint: a directory on disk or a compiled-in shipped one.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum CheckpointSource {
    /// A checkpoint directory, or its `checkpoint.json`, as given.
    Directory(PathBuf),
    /// A shipped checkpoint compiled into the binary.
    Embedded(&'static ShippedCheckpoint),
}

impl CheckpointSource {
    /// Resolves a checkpoint reference by the rule in this module's documentation.
    pub fn resolve(reference: &Path) -> Result<Self, ModelError> {
        let text = reference.to_str().unwrap_or_default();
        if let Some(name) = text.strip_prefix(EMBEDDED_PREFIX) {
            return shipped(name)
                .map(Self::Embedded)
                .ok_or_else(|| ModelError::NoCheckpoint {
                    reference: text.to_string(),
                    reason: format!("no shipped checkpoint is called `{name}`"),
                    shipped: shipped_names(),
                });
        }
        if reference.is_dir() {
            if !reference.join(CHECKPOINT_FILE).is_file() {
                return Err(ModelError::Checkpoint {
                    path: reference.to_path_buf(),
                    reason: format!(
                        "incomplete: it holds no {CHECKPOINT_FILE} (`cgd train` writes it \
                         last, after the first epoch)"
                    ),
                });
            }
            return Ok(Self::Directory(reference.to_path_buf()));
        }
        if reference.is_file() {
            return Ok(Self::Directory(reference.to_path_buf()));
        }
        if let Some(name) = shipped_name(reference) {
            let local = Path::new("checkpoints").join(name.name);
            if local.is_dir() && local != reference {
                return Self::resolve(&local);
            }
            return Ok(Self::Embedded(name));
        }
        Err(ModelError::NoCheckpoint {
            reference: reference.display().to_string(),
            reason: "no such file or directory".into(),
            shipped: shipped_names(),
        })
    }

    /// How outputs and messages name it: the path as given, or `embedded:NAME` (which
    /// [`CheckpointSource::resolve`] reads back).
    pub fn label(&self) -> String {
        match self {
            Self::Directory(path) => path.display().to_string(),
            Self::Embedded(s) => format!("{EMBEDDED_PREFIX}{}", s.name),
        }
    }

    /// The path errors about its `checkpoint.json` name.
    pub fn json_path(&self) -> PathBuf {
        match self {
            Self::Directory(path) => checkpoint_json_path(path),
            Self::Embedded(s) => {
                PathBuf::from(format!("{EMBEDDED_PREFIX}{}", s.name)).join(CHECKPOINT_FILE)
            }
        }
    }

    /// The path errors about one of its files name.
    pub fn file_path(&self, name: &str) -> PathBuf {
        self.json_path()
            .parent()
            .map(|dir| dir.join(name))
            .unwrap_or_else(|| PathBuf::from(name))
    }

    /// The bytes of one of its files (`checkpoint.json`, `envelope.json`, its weights), or
    /// `None` when it has no such file.
    pub fn read(&self, name: &str) -> Result<Option<Cow<'static, [u8]>>, ModelError> {
        match self {
            Self::Embedded(s) => Ok(s.file(name).map(Cow::Borrowed)),
            Self::Directory(_) => {
                // a directory's checkpoint.json, or the file it was given as
                let path = if name == CHECKPOINT_FILE {
                    self.json_path()
                } else {
                    self.file_path(name)
                };
                // metadata at most 64 MiB, weights at most 2 GiB; a device or FIFO refused
                let limit = if name.ends_with(".json") {
                    cgd_io::MAX_INPUT_BYTES
                } else {
                    cgd_io::MAX_DATA_BYTES
                };
                match cgd_io::read_limited(&path, limit) {
                    Ok(bytes) => Ok(Some(Cow::Owned(bytes))),
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
                    Err(e) => Err(ModelError::io(path, e)),
                }
            }
        }
    }

    /// Its `checkpoint.json`, read and checked.
    pub fn meta(&self) -> Result<CheckpointMeta, ModelError> {
        let json_path = self.json_path();
        let bytes = self.read(CHECKPOINT_FILE)?.ok_or_else(|| match self {
            Self::Directory(path) if !path.exists() => ModelError::NoCheckpoint {
                reference: path.display().to_string(),
                reason: "no such file or directory".into(),
                shipped: shipped_names(),
            },
            _ => ModelError::Checkpoint {
                path: json_path.clone(),
                reason: "incomplete: the file is missing".into(),
            },
        })?;
        let text = std::str::from_utf8(&bytes).map_err(|e| ModelError::Checkpoint {
            path: json_path.clone(),
            reason: format!("not UTF-8 text: {e}"),
        })?;
        crate::checkpoint::parse_checkpoint_meta(text, &json_path)
    }

    /// Loads its student for inference on `device`, the weights checked against the SHA-256
    /// its `checkpoint.json` records, and returns the metadata beside it.
    pub fn load_student_with_meta(
        &self,
        device: &Device,
    ) -> Result<(Student, CheckpointMeta), ModelError> {
        let meta = self.meta()?;
        let name = meta.files.inference_weights.clone();
        let path = self.file_path(&name);
        let weights = self.read(&name)?.ok_or_else(|| ModelError::Checkpoint {
            path: self.json_path(),
            reason: format!(
                "incomplete: its inference weights {name} (files.inference_weights) are missing"
            ),
        })?;
        match (self, meta.files.sha256.get(&name)) {
            (_, Some(expected)) => {
                let found = cgd_io::sha256_bytes(&weights);
                if &found != expected {
                    return Err(ModelError::Corrupted {
                        path,
                        expected: expected.clone(),
                        found,
                    });
                }
            }
            (Self::Embedded(_), None) => {
                return Err(ModelError::Checkpoint {
                    path: self.json_path(),
                    reason: format!("records no SHA-256 of {name}: a shipped checkpoint must"),
                })
            }
            (Self::Directory(_), None) => {}
        }
        let student =
            crate::checkpoint::build_student(&meta, &self.json_path(), &path, &weights, device)?;
        Ok((student, meta))
    }
}

/// The shipped checkpoint a reference names as `NAME`, `checkpoints/NAME` or
/// `./checkpoints/NAME`, if any.
fn shipped_name(reference: &Path) -> Option<&'static ShippedCheckpoint> {
    let parts: Vec<&str> = reference
        .components()
        .filter(|c| !matches!(c, Component::CurDir))
        .map(|c| c.as_os_str().to_str())
        .collect::<Option<Vec<_>>>()?;
    match parts.as_slice() {
        [name] | ["checkpoints", name] => shipped(name),
        _ => None,
    }
}

/// Loads the student of a checkpoint directory (or its `checkpoint.json`) for inference on
/// `device`. Names of shipped checkpoints are resolved by [`CheckpointSource::resolve`], not here.
pub fn load_student(checkpoint: &Path, device: &Device) -> Result<Student, ModelError> {
    load_student_with_meta(checkpoint, device).map(|(s, _)| s)
}

/// [`load_student`] plus the checkpoint's metadata (data set hash, epoch, training config).
pub fn load_student_with_meta(
    checkpoint: &Path,
    device: &Device,
) -> Result<(Student, CheckpointMeta), ModelError> {
    CheckpointSource::Directory(checkpoint.to_path_buf()).load_student_with_meta(device)
}

/// Reads the envelope of a checkpoint (a folder or a shipped one); `Ok(None)` when it has none.
pub fn read_envelope(
    checkpoint: &CheckpointSource,
) -> Result<Option<ObservationEnvelope>, ModelError> {
    match checkpoint.read(ENVELOPE_FILE)? {
        Some(bytes) => parse_envelope(&bytes, &checkpoint.file_path(ENVELOPE_FILE)).map(Some),
        None => Ok(None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_resolve_by_the_documented_rule() {
        // the test runs in crates/models, where ./checkpoints does not exist
        let ddpm = CheckpointSource::resolve(Path::new("ddpm")).unwrap();
        assert_eq!(ddpm.label(), "embedded:ddpm");
        for reference in [
            "checkpoints/mlp",
            "./checkpoints/mlp",
            "embedded:mlp",
            "mlp",
        ] {
            let s = CheckpointSource::resolve(Path::new(reference)).unwrap();
            assert_eq!(s.label(), "embedded:mlp", "{reference}");
        }
        // a label reads back as itself
        assert_eq!(
            CheckpointSource::resolve(Path::new(&ddpm.label())).unwrap(),
            ddpm
        );
        // an existing directory is that directory, whatever its name
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../checkpoints/ddpm");
        let dir = CheckpointSource::resolve(&repo).unwrap();
        assert_eq!(dir, CheckpointSource::Directory(repo.clone()));
        assert_eq!(dir.meta().unwrap().files, ddpm.meta().unwrap().files);
        for (reference, wanted) in [
            ("nope", "nope: no checkpoint: no such file or directory"),
            ("other/ddpm", "other/ddpm: no checkpoint: no such file"),
            (
                "embedded:nope",
                "embedded:nope: no checkpoint: no shipped checkpoint is called `nope`",
            ),
        ] {
            let e = CheckpointSource::resolve(Path::new(reference))
                .unwrap_err()
                .to_string();
            assert!(e.starts_with(wanted), "{e}");
            assert!(e.contains("ddpm, mlp, ddpm-flight, mlp-flight"), "{e}");
        }
        let empty = tempfile::tempdir().unwrap();
        let e = CheckpointSource::resolve(empty.path())
            .unwrap_err()
            .to_string();
        assert!(e.contains("incomplete: it holds no checkpoint.json"), "{e}");
    }

    #[test]
    fn every_embedded_checkpoint_loads_with_its_weights_hash_checked() {
        let device = crate::default_device();
        for s in &crate::shipped::SHIPPED {
            let embedded = CheckpointSource::Embedded(s);
            let (student, meta) = embedded.load_student_with_meta(&device).unwrap();
            assert_eq!(student.kind(), meta.student_kind, "{}", s.name);
            assert!(embedded
                .read(crate::checkpoint::ENVELOPE_FILE)
                .unwrap()
                .is_some());
            assert!(embedded.read("model-e0001.bpk").unwrap().is_none());
        }
    }
}
