//! Writing outputs: one atomic writer (a temporary beside the target, synced, then renamed)
//! and [`StagedOutputs`], which replace every output of a command or none. Only regular files
//! are replaced: a target that is a folder, a named pipe, a device or a socket is refused, and
//! so is a read-only one, before anything is written (cgd never writes into such a target in
//! place: a pipe with no reader would block, and a rename would put a file where the pipe or
//! device was). Two outputs of one command that resolve to the same file are refused too.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::IoError;

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// A fresh temporary path beside `path` (same folder, so a rename is atomic), hidden, unique in
/// this process, and ending with `path`'s own extension (writers that pick a format by
/// extension, such as the plotters, write it as they would the target).
pub fn temp_path_beside(path: &Path) -> PathBuf {
    let name = path
        .file_stem()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    let mut file = format!(".{name}.{}-{n}.tmp", std::process::id());
    if let Some(ext) = path.extension() {
        file.push('.');
        file.push_str(&ext.to_string_lossy());
    }
    path.with_file_name(file)
}

/// Where [`StagedOutputs::commit`] keeps a target's old bytes until every rename is done.
fn backup_path_beside(path: &Path) -> PathBuf {
    let mut name = temp_path_beside(path).into_os_string();
    name.push(".bak");
    PathBuf::from(name)
}

#[cfg(unix)]
fn kind_of(file_type: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if file_type.is_fifo() {
        "a named pipe (FIFO)"
    } else if file_type.is_char_device() {
        "a character device"
    } else if file_type.is_block_device() {
        "a block device"
    } else if file_type.is_socket() {
        "a socket"
    } else {
        "not a file"
    }
}

#[cfg(not(unix))]
fn kind_of(_file_type: &std::fs::FileType) -> &'static str {
    "not a file"
}

/// Why cgd will not replace `path` with a file it writes, if it will not. An absent target is
/// fine (its folder is created when missing); the target is never opened unless it is a
/// regular file, so a named pipe cannot block this.
fn refusal(path: &Path) -> Option<String> {
    let meta = std::fs::metadata(path).ok()?;
    let file_type = meta.file_type();
    if file_type.is_dir() {
        return Some("is a folder, not a file: name a file".into());
    }
    if !file_type.is_file() {
        return Some(format!(
            "is {}, not a regular file: cgd writes an output by replacing a regular file, so it \
             refuses this one (name a regular file)",
            kind_of(&file_type)
        ));
    }
    if meta.permissions().readonly() {
        return Some("is read-only: make it writable or name another file".into());
    }
    // an immutable file, or one this user may not write: opened, never truncated
    if let Err(e) = OpenOptions::new().write(true).open(path) {
        return Some(format!(
            "cannot be written ({e}): make it writable or name another file"
        ));
    }
    None
}

/// Refuses `path` as an output when it exists and is not a writable regular file (a folder, a
/// named pipe, a device, a socket, a read-only or immutable file); nothing is written.
pub fn check_replaceable(path: &Path) -> Result<(), IoError> {
    match refusal(path) {
        Some(reason) => Err(IoError::Refused {
            path: path.display().to_string(),
            reason,
        }),
        None => Ok(()),
    }
}

/// The file `path` names once every symbolic link and `.`/`..` of its folder is resolved: its
/// folder's canonical path (the deepest existing ancestor's, the rest appended) and its own
/// name. Two outputs with the same resolved path are the same file.
pub fn resolved_path(path: &Path) -> PathBuf {
    let absolute = if path.is_absolute() {
        path.to_path_buf()
    } else {
        match std::env::current_dir() {
            Ok(dir) => dir.join(path),
            Err(_) => path.to_path_buf(),
        }
    };
    let (Some(name), Some(parent)) = (absolute.file_name(), absolute.parent()) else {
        return absolute;
    };
    let parts: Vec<Component<'_>> = parent.components().collect();
    for existing in (1..=parts.len()).rev() {
        let prefix: PathBuf = parts[..existing].iter().collect();
        let Ok(mut resolved) = std::fs::canonicalize(&prefix) else {
            continue;
        };
        for part in &parts[existing..] {
            match part {
                Component::ParentDir => {
                    resolved.pop();
                }
                Component::Normal(n) => resolved.push(n),
                _ => {}
            }
        }
        resolved.push(name);
        return resolved;
    }
    absolute
}

/// Refuses the outputs of one command, before anything is written, when two of them resolve
/// to the same file ([`resolved_path`]: `--out p.mcap` and the `--mcap` beside it, say) or one
/// cannot be replaced ([`check_replaceable`]). Each output comes with how the command line
/// named it (`--out`, `--plot (default: beside --out)`), for the message.
pub fn check_distinct_outputs(outputs: &[(&str, &Path)]) -> Result<(), IoError> {
    let resolved: Vec<PathBuf> = outputs.iter().map(|(_, p)| resolved_path(p)).collect();
    for (i, (label, path)) in outputs.iter().enumerate() {
        if let Some(j) = resolved[..i].iter().position(|r| r == &resolved[i]) {
            return Err(IoError::Refused {
                path: path.display().to_string(),
                reason: format!(
                    "named by both {} and {label}: give each output its own file",
                    outputs[j].0
                ),
            });
        }
    }
    for (_, path) in outputs {
        check_replaceable(path)?;
    }
    Ok(())
}

/// Writes `bytes` to `path` atomically: a temporary file beside it (its folder created when
/// missing), synced, then renamed over `path`. A failure leaves `path` as it was; a target
/// that is not a writable regular file is refused ([`check_replaceable`]).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(reason) = refusal(path) {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            reason,
        ));
    }
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    let tmp = temp_path_beside(path);
    let result = (|| {
        let mut file = File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[derive(Debug)]
struct Staged {
    tmp: PathBuf,
    target: PathBuf,
    resolved: PathBuf,
}

/// Outputs staged as temporaries and renamed over their targets only when every one was
/// written: a command with several outputs either replaces them all or none. A target named
/// twice, or one that cannot be replaced, is refused when staged and again before the first
/// rename; a rename that fails puts back the targets already replaced. No temporary is left.
#[derive(Debug, Default)]
pub struct StagedOutputs {
    staged: Vec<Staged>,
}

impl StagedOutputs {
    /// No output staged yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// The temporary to write `target` to (its folder is created); renamed by [`Self::commit`].
    pub fn stage(&mut self, target: &Path) -> Result<PathBuf, IoError> {
        let resolved = resolved_path(target);
        if let Some(other) = self.staged.iter().find(|s| s.resolved == resolved) {
            return Err(IoError::Refused {
                path: target.display().to_string(),
                reason: format!(
                    "written twice by one command (also as {}): give each output its own file",
                    other.target.display()
                ),
            });
        }
        check_replaceable(target)?;
        if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| IoError::io(parent, e))?;
        }
        let tmp = temp_path_beside(target);
        self.staged.push(Staged {
            tmp: tmp.clone(),
            target: target.to_path_buf(),
            resolved,
        });
        Ok(tmp)
    }

    /// Stages `target` with `bytes` as its content (written and synced now).
    pub fn write(&mut self, target: &Path, bytes: &[u8]) -> Result<(), IoError> {
        let tmp = self.stage(target)?;
        let written = (|| {
            let mut file = File::create(&tmp)?;
            file.write_all(bytes)?;
            file.sync_all()
        })();
        written.map_err(|e| IoError::io(target, e))
    }

    /// Drops `target` from the outputs (its temporary is removed): it will not be replaced.
    pub fn discard(&mut self, target: &Path) {
        self.staged.retain(|s| {
            let keep = s.target != target;
            if !keep {
                let _ = std::fs::remove_file(&s.tmp);
            }
            keep
        });
    }

    /// Renames every temporary over its target. Every target is checked first (none may have
    /// become a folder, a pipe or read-only since it was staged); each one replaced keeps its
    /// old bytes beside it until all are, so that a failing rename puts them back.
    pub fn commit(mut self) -> Result<(), IoError> {
        let staged = std::mem::take(&mut self.staged);
        let remove_temporaries = |staged: &[Staged]| {
            for s in staged {
                let _ = std::fs::remove_file(&s.tmp);
            }
        };
        if let Some(e) = staged
            .iter()
            .find_map(|s| check_replaceable(&s.target).err())
        {
            remove_temporaries(&staged);
            return Err(e);
        }
        let mut replaced: Vec<(&Path, Option<PathBuf>)> = Vec::with_capacity(staged.len());
        let mut failure = None;
        for s in &staged {
            let backup = if std::fs::symlink_metadata(&s.target).is_ok() {
                let backup = backup_path_beside(&s.target);
                let kept = std::fs::hard_link(&s.target, &backup)
                    .or_else(|_| std::fs::copy(&s.target, &backup).map(|_| ()));
                if let Err(e) = kept {
                    failure = Some(IoError::io(&s.target, e));
                    break;
                }
                Some(backup)
            } else {
                None
            };
            match std::fs::rename(&s.tmp, &s.target) {
                Ok(()) => replaced.push((&s.target, backup)),
                Err(e) => {
                    if let Some(backup) = backup {
                        let _ = std::fs::remove_file(backup);
                    }
                    failure = Some(IoError::io(&s.target, e));
                    break;
                }
            }
        }
        match failure {
            None => {
                for backup in replaced.into_iter().filter_map(|(_, b)| b) {
                    let _ = std::fs::remove_file(backup);
                }
                Ok(())
            }
            Some(e) => {
                for (target, backup) in replaced.into_iter().rev() {
                    let _ = match backup {
                        Some(backup) => std::fs::rename(backup, target),
                        None => std::fs::remove_file(target),
                    };
                }
                remove_temporaries(&staged);
                Err(e)
            }
        }
    }
}

impl Drop for StagedOutputs {
    /// Whatever was not committed is removed.
    fn drop(&mut self) {
        for s in &self.staged {
            let _ = std::fs::remove_file(&s.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("sub/a.json");
        write_atomically(&target, b"one").unwrap();
        write_atomically(&target, b"two").unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"two");
        assert_eq!(names(&dir.path().join("sub")), ["a.json"]);
    }

    #[test]
    fn staged_outputs_replace_all_or_none() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.json");
        std::fs::write(&a, "old").unwrap();
        {
            let mut staged = StagedOutputs::new();
            let tmp = staged.stage(&a).unwrap();
            assert_eq!(tmp.extension().unwrap(), "json");
            std::fs::write(&tmp, "new").unwrap();
            // dropped without commit: the old file stays, the temporary goes
        }
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "old");
        assert_eq!(names(dir.path()), ["a.json"]);
        let mut staged = StagedOutputs::new();
        staged.write(&a, b"new").unwrap();
        staged.write(&dir.path().join("b.csv"), b"b").unwrap();
        let c = dir.path().join("c.png");
        staged.write(&c, b"c").unwrap();
        staged.discard(&c);
        staged.commit().unwrap();
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "new");
        assert_eq!(names(dir.path()), ["a.json", "b.csv"]);
    }

    /// A rename that fails half-way (the second target's folder vanished) puts the first
    /// target back and leaves neither temporaries nor backups.
    #[test]
    fn a_failing_rename_puts_back_the_targets_already_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.json");
        let fresh = dir.path().join("fresh.md");
        std::fs::write(&a, "old a").unwrap();
        let mut staged = StagedOutputs::new();
        staged.write(&a, b"new a").unwrap();
        staged.write(&fresh, b"new").unwrap();
        staged
            .write(&dir.path().join("sub/b.json"), b"new b")
            .unwrap();
        std::fs::remove_dir_all(dir.path().join("sub")).unwrap();
        let e = staged.commit().unwrap_err().to_string();
        assert!(e.contains("b.json"), "{e}");
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "old a");
        assert_eq!(names(dir.path()), ["a.json"]);
    }

    #[test]
    fn two_outputs_resolving_to_one_file_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        let plan = dir.path().join("p.json");
        let same = dir.path().join("sub/../new/./../p.json");
        let e = check_distinct_outputs(&[("--out", &plan), ("--mcap", &same)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--out") && e.contains("--mcap"), "{e}");
        check_distinct_outputs(&[("--out", &plan), ("--plot", &dir.path().join("p.png"))]).unwrap();
        // a folder reached through a link is the folder itself
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(dir.path().join("sub"), dir.path().join("link")).unwrap();
            let a = dir.path().join("link/x.png");
            let b = dir.path().join("sub/x.png");
            assert_eq!(resolved_path(&a), resolved_path(&b));
            assert!(check_distinct_outputs(&[("--out", &a), ("--plot", &b)]).is_err());
        }
        let mut staged = StagedOutputs::new();
        staged.stage(&plan).unwrap();
        let e = staged.stage(&same).unwrap_err().to_string();
        assert!(e.contains("twice"), "{e}");
        drop(staged);
        assert_eq!(names(dir.path()).len(), 1 + usize::from(cfg!(unix)));
    }

    #[test]
    fn a_read_only_target_is_refused_and_kept() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("p.png");
        std::fs::write(&png, "old").unwrap();
        let mut permissions = std::fs::metadata(&png).unwrap().permissions();
        permissions.set_readonly(true);
        std::fs::set_permissions(&png, permissions).unwrap();
        let e = write_atomically(&png, b"new").unwrap_err().to_string();
        assert!(e.contains("read-only"), "{e}");
        let e = StagedOutputs::new().stage(&png).unwrap_err().to_string();
        assert!(e.contains("p.png") && e.contains("read-only"), "{e}");
        assert_eq!(std::fs::read_to_string(&png).unwrap(), "old");
        assert_eq!(names(dir.path()), ["p.png"]);
    }

    /// A named pipe (and, where this user may make one, a device node) is refused without
    /// being opened, and stays what it was.
    #[cfg(unix)]
    #[test]
    fn a_pipe_or_device_target_is_refused_and_left_as_it_is() {
        use std::os::unix::fs::FileTypeExt;
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("p.json");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(made.success());
        let mut targets = vec![fifo];
        let device = dir.path().join("d.png");
        let made = std::process::Command::new("mknod")
            .arg(&device)
            .args(["c", "1", "3"])
            .stderr(std::process::Stdio::null())
            .status();
        if made.is_ok_and(|s| s.success()) {
            targets.push(device);
        }
        for target in &targets {
            let e = write_atomically(target, b"x").unwrap_err().to_string();
            assert!(e.contains("not a regular file"), "{e}");
            let e = StagedOutputs::new().stage(target).unwrap_err().to_string();
            assert!(e.contains("not a regular file"), "{e}");
            let e = check_distinct_outputs(&[("--out", target)])
                .unwrap_err()
                .to_string();
            assert!(e.contains("not a regular file"), "{e}");
            let kind = std::fs::symlink_metadata(target).unwrap().file_type();
            assert!(kind.is_fifo() || kind.is_char_device(), "{target:?}");
        }
        assert_eq!(names(dir.path()).len(), targets.len());
    }
}
