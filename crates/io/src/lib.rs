//! Reading inputs and writing outputs safely, for every crate that does: one atomic writer and
//! staged outputs that replace all or none (in [`outputs`]), reading an input with a size
//! limit (in `read`), an advisory lock per output so that a second writer is refused at once
//! with the holder named, the SHA-256 of a file, strict TOML and JSON parsing whose errors are
//! one line naming the file and the field, and an error's causes on one line.

mod outputs;
mod read;

use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

pub use outputs::{
    check_distinct_outputs, check_replaceable, resolved_path, temp_path_beside, write_atomically,
    StagedOutputs,
};
pub use read::{
    read_limited, read_to_string_limited, regular_file_metadata, MAX_DATA_BYTES, MAX_INPUT_BYTES,
};

/// Errors of this crate; each names the file it concerns, on one line.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// A file could not be read, written, renamed or locked.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's error (in the message, so not also a `source`).
        error: std::io::Error,
    },
    /// Another process holds the output's lock.
    #[error(
        "{target}: another process ({holder}) is writing it (lock file {lock}); wait for it to \
         finish or stop it"
    )]
    Locked {
        /// The output being written.
        target: String,
        /// Who holds it: `pid N`, or `unknown pid`.
        holder: String,
        /// The lock file.
        lock: String,
    },
    /// A TOML file is malformed or does not fit its type.
    #[error("{0}")]
    Toml(String),
    /// A JSON text is malformed or does not fit its type.
    #[error("{0}")]
    Json(String),
    /// An output that cgd will not replace (not a regular file, read-only, or named twice by
    /// one command); nothing was written.
    #[error("{path}: {reason}")]
    Refused {
        /// The output.
        path: String,
        /// Why, and what to do instead.
        reason: String,
    },
    /// A value could not be written as JSON.
    #[error("{path}: {message}")]
    JsonWrite {
        /// The file.
        path: String,
        /// serde_json's message.
        message: String,
    },
}

impl IoError {
    fn io(path: &Path, error: std::io::Error) -> Self {
        IoError::Io {
            path: path.display().to_string(),
            error,
        }
    }
}

/// How [`write_json_atomically`] lays a file out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JsonLayout {
    /// Indented, one field per line (files people read).
    Pretty,
    /// One line (large files only scripts read).
    Compact,
}

/// The workspace's one JSON writer: `value` serialised as `layout` says, then written with
/// [`write_atomically`]. Errors name the file.
pub fn write_json_atomically<T: serde::Serialize + ?Sized>(
    path: &Path,
    value: &T,
    layout: JsonLayout,
) -> Result<(), IoError> {
    let text = match layout {
        JsonLayout::Pretty => serde_json::to_string_pretty(value),
        JsonLayout::Compact => serde_json::to_string(value),
    }
    .map_err(|e| IoError::JsonWrite {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    write_atomically(path, text.as_bytes()).map_err(|error| IoError::io(path, error))
}

/// The lock file of an output file: `NAME.lock` beside it.
pub fn lock_path_for_file(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_else(|| "out".into());
    name.push(".lock");
    path.with_file_name(name)
}

/// The lock file of an output folder: `DIR/.cgd.lock`.
pub fn lock_path_for_dir(dir: &Path) -> PathBuf {
    dir.join(".cgd.lock")
}

/// An advisory, exclusive lock on one output, held until dropped. The lock file holds the
/// holder's process id (decimal text and a newline); the operating system releases the lock
/// when the process ends, however it ends, and the file is removed when the lock is dropped.
#[derive(Debug)]
pub struct OutputLock {
    file: File,
    path: PathBuf,
}

impl OutputLock {
    /// Locks `target` (a file or a folder) through the lock file `lock`: refused at once,
    /// naming the holder, when another process holds it.
    pub fn acquire(target: &Path, lock: &Path) -> Result<Self, IoError> {
        if let Some(parent) = lock.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| IoError::io(parent, e))?;
        }
        // A holder removes the file just before it unlocks; a file we locked after that
        // removal is no longer the lock file, so try again on the new one.
        for _ in 0..8 {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(lock)
                .map_err(|e| IoError::io(lock, e))?;
            match file.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => {
                    let mut text = String::new();
                    let _ = file.read_to_string(&mut text);
                    let holder = match text.trim().parse::<u32>() {
                        Ok(pid) => format!("pid {pid}"),
                        Err(_) => "unknown pid".to_string(),
                    };
                    return Err(IoError::Locked {
                        target: target.display().to_string(),
                        holder,
                        lock: lock.display().to_string(),
                    });
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(IoError::io(lock, e)),
            }
            if !same_file(&file, lock) {
                continue;
            }
            let written = (|| {
                file.set_len(0)?;
                file.write_all(format!("{}\n", std::process::id()).as_bytes())?;
                file.flush()
            })();
            written.map_err(|e| IoError::io(lock, e))?;
            return Ok(Self {
                file,
                path: lock.to_path_buf(),
            });
        }
        Err(IoError::io(
            lock,
            std::io::Error::other("the lock file keeps being replaced"),
        ))
    }

    /// Locks an output file through `NAME.lock` beside it.
    pub fn for_file(path: &Path) -> Result<Self, IoError> {
        Self::acquire(path, &lock_path_for_file(path))
    }

    /// Locks an output folder (created when missing) through `DIR/.cgd.lock`.
    pub fn for_dir(dir: &Path) -> Result<Self, IoError> {
        Self::acquire(dir, &lock_path_for_dir(dir))
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // removed while still held, so nobody can lock the old file in between
        let _ = std::fs::remove_file(&self.path);
        let _ = self.file.unlock();
    }
}

#[cfg(unix)]
fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_file: &File, path: &Path) -> bool {
    path.exists()
}

/// The SHA-256 of a regular file's bytes, as 64 lowercase hex digits; anything else (a device
/// such as `/dev/zero`, a FIFO, a folder, a link to one of them) is refused at once
/// ([`regular_file_metadata`]).
pub fn sha256_file(path: &Path) -> std::io::Result<String> {
    regular_file_metadata(path)?;
    let mut file = File::open(path)?;
    let mut hasher = Sha256::new();
    let mut buffer = vec![0u8; 1 << 16];
    loop {
        let n = file.read(&mut buffer)?;
        if n == 0 {
            break;
        }
        hasher.update(&buffer[..n]);
    }
    Ok(hex(&hasher.finalize()))
}

/// The SHA-256 of bytes already in memory, as 64 lowercase hex digits (as [`sha256_file`]).
pub fn sha256_bytes(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// Parses TOML text strictly into `T` (unknown keys are refused by `T`'s serde attributes);
/// an error is one line: `SOURCE: field `a.b`: message (line N)`, or `SOURCE: line N: message`
/// for a syntax error.
pub fn parse_toml<T: serde::de::DeserializeOwned>(text: &str, source: &str) -> Result<T, IoError> {
    let deserializer = toml::Deserializer::new(text);
    serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.inner();
        let message = one_line(inner.message());
        let line = inner
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        let at = line.map(|l| format!(" (line {l})")).unwrap_or_default();
        IoError::Toml(if path.is_empty() || path == "." {
            match line {
                Some(l) => format!("{source}: line {l}: {message}"),
                None => format!("{source}: {message}"),
            }
        } else {
            format!("{source}: field `{path}`: {message}{at}")
        })
    })
}

/// Parses JSON text strictly into `T`, exactly one value (anything but white space after it is
/// refused: a second value is never silently ignored); an error is one line: `SOURCE: field
/// `a.b`: message`, or `SOURCE: message` for a syntax error.
pub fn parse_json<T: serde::de::DeserializeOwned>(text: &str, source: &str) -> Result<T, IoError> {
    let mut deserializer = serde_json::Deserializer::from_str(text);
    let value = serde_path_to_error::deserialize(&mut deserializer).map_err(|e| {
        let path = e.path().to_string();
        let message = one_line(&e.inner().to_string());
        IoError::Json(if path.is_empty() || path == "." {
            format!("{source}: {message}")
        } else {
            format!("{source}: field `{path}`: {message}")
        })
    })?;
    deserializer
        .end()
        .map_err(|e| IoError::Json(format!("{source}: {}", one_value_only(&e))))?;
    Ok(value)
}

/// The message for text after a JSON document's one value (serde_json's `trailing characters
/// at line L column C`, and why it is refused).
pub fn one_value_only(error: &serde_json::Error) -> String {
    format!(
        "{} (a JSON file holds exactly one value; a second one is refused, never ignored)",
        one_line(&error.to_string())
    )
}

/// Reads (at most [`MAX_INPUT_BYTES`], a regular file only: [`read_to_string_limited`]) and
/// parses a TOML file with [`parse_toml`].
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, IoError> {
    let text = read_to_string_limited(path, MAX_INPUT_BYTES).map_err(|e| IoError::io(path, e))?;
    parse_toml(&text, &path.display().to_string())
}

/// An error and its causes (its `source()` chain) on one line, each cause once: a cause whose
/// text the message already holds (an error type that prints its source and also returns it)
/// is skipped; long numbers are shortened ([`one_line`]). What the `cgd` binary prints after
/// `error: `, and the Python package's exception messages.
pub fn error_line(error: &(dyn std::error::Error + 'static)) -> String {
    let mut message = String::new();
    let mut cause = Some(error);
    while let Some(e) = cause {
        let text = e.to_string();
        if !text.is_empty() && !message.contains(&text) {
            if !message.is_empty() {
                message.push_str(": ");
            }
            message.push_str(&text);
        }
        cause = e.source();
    }
    one_line(&message)
}

/// A message on one line: its lines joined with `; `, and every number written with more than
/// 17 digits (what `{}` makes of 1e308) shortened to scientific notation, except an integer
/// of up to 20 digits, which every `u64` is (`18446744073709551615` stays as written).
pub fn one_line(message: &str) -> String {
    let joined = message
        .split('\n')
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ");
    short_numbers(&joined)
}

/// `text` with every decimal number of more than 17 digits written as `{:e}` (`1e308`), but
/// for integers of up to 20 digits (every `u64`), which are kept as written.
pub fn short_numbers(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let bytes = text.as_bytes();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i].is_ascii_digit() && (i == 0 || !bytes[i - 1].is_ascii_alphanumeric()) {
            let start = i;
            let mut digits = 0;
            let mut seen_dot = false;
            while i < bytes.len() {
                if bytes[i].is_ascii_digit() {
                    digits += 1;
                } else if bytes[i] == b'.'
                    && !seen_dot
                    && i + 1 < bytes.len()
                    && bytes[i + 1].is_ascii_digit()
                {
                    seen_dot = true;
                } else {
                    break;
                }
                i += 1;
            }
            let number = &text[start..i];
            // an integer of up to 20 digits (any u64 or i64: a count, a seed, one past
            // u64::MAX) is echoed as written
            let integer = !seen_dot && digits <= 20;
            match number.parse::<f64>() {
                Ok(v) if digits > 17 && !integer => out.push_str(&format!("{v:e}")),
                _ => out.push_str(number),
            }
        } else {
            let c = text[i..].chars().next().unwrap_or(' ');
            out.push(c);
            i += c.len_utf8();
        }
    }
    out
}

/// Mutations of a valid input's text, for the property tests of every input format (scenario,
/// plan, TOML configs, checkpoint metadata): each `(position, kind, byte)` operation replaces,
/// deletes or inserts a character, cuts the text, swaps a number for a hostile one or
/// duplicates a slice. The result is always valid UTF-8.
pub fn mutate(text: &str, operations: &[(usize, u8, u8)]) -> String {
    const HOSTILE: [&str; 12] = [
        "1e308",
        "-1e308",
        "0",
        "-0.0",
        "1e-320",
        "NaN",
        "inf",
        "18446744073709551616",
        "-1",
        "\"x\"",
        "[]",
        "null",
    ];
    let mut chars: Vec<char> = text.chars().collect();
    for &(position, kind, byte) in operations {
        if chars.is_empty() {
            chars.push(byte as char);
            continue;
        }
        let at = position % chars.len();
        let c = char::from(byte.clamp(b' ', b'~'));
        match kind % 6 {
            0 => chars[at] = c,
            1 => {
                chars.remove(at);
            }
            2 => chars.insert(at, c),
            3 => chars.truncate(at),
            4 => {
                // the number (or word) around `at`, replaced by a hostile value
                let is_token = |c: &char| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '+');
                let mut start = at;
                while start > 0 && is_token(&chars[start - 1]) {
                    start -= 1;
                }
                let mut end = at;
                while end < chars.len() && is_token(&chars[end]) {
                    end += 1;
                }
                let value = HOSTILE[byte as usize % HOSTILE.len()];
                chars.splice(start..end, value.chars());
            }
            _ => {
                let end = (at + 1 + byte as usize).min(chars.len());
                let slice: Vec<char> = chars[at..end].to_vec();
                chars.splice(at..at, slice);
            }
        }
    }
    chars.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_is_refused_naming_the_holder_then_granted_after_release() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("d.mcap");
        let first = OutputLock::for_file(&target).unwrap();
        let text = std::fs::read_to_string(first.path()).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
        let e = OutputLock::for_file(&target).unwrap_err().to_string();
        assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
        assert!(e.contains("d.mcap"), "{e}");
        drop(first);
        assert!(!lock_path_for_file(&target).exists());
        let again = OutputLock::for_dir(&dir.path().join("ckpt")).unwrap();
        drop(again);
        OutputLock::for_file(&target).unwrap();
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Outer {
        name: String,
        inner: Inner,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        count: usize,
    }

    #[test]
    fn toml_errors_are_one_line_naming_the_field() {
        let e = parse_toml::<Outer>("name = \"a\"\n[inner]\ncount = \"x\"\n", "f.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("f.toml: field `inner.count`: "), "{e}");
        assert!(e.contains("line 3"), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
        let e = parse_toml::<Outer>("name = \"a\"\n[inner]\ncount = 1\nextra = 2\n", "f.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("extra") && e.contains("inner"), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
        let e = parse_toml::<Outer>("name = \n", "f.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("f.toml: line 1: "), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
    }

    #[test]
    fn json_holds_exactly_one_value() {
        let one = parse_json::<Inner>("{\"count\": 1}\n  \n", "f.json").unwrap();
        assert_eq!(one.count, 1);
        for text in [
            "{\"count\": 1}{\"count\": 2}",
            "{\"count\": 1}\n{\"count\": 2}",
            "{\"count\": 1} x",
        ] {
            let e = parse_json::<Inner>(text, "f.json").unwrap_err().to_string();
            assert!(e.starts_with("f.json: trailing characters"), "{e}");
            assert_eq!(e.lines().count(), 1, "{e}");
        }
    }

    #[test]
    fn long_numbers_are_shortened() {
        let huge = format!("got {} m, limit 2.5", 1e308);
        assert_eq!(one_line(&huge), "got 1e308 m, limit 2.5");
        assert_eq!(short_numbers("x 0.000000000000000000123 y"), "x 1.23e-19 y");
        assert_eq!(
            short_numbers("épsilon 12 ab123456789012345678901"),
            "épsilon 12 ab123456789012345678901"
        );
        assert_eq!(one_line("a\n  b\n"), "a; b");
        // counts and seeds are integers, echoed as such
        assert_eq!(
            one_line("got 18446744073709551615, max 100000"),
            "got 18446744073709551615, max 100000"
        );
        assert_eq!(
            short_numbers("got 18446744073709551616"),
            "got 18446744073709551616"
        );
        assert_eq!(short_numbers(&format!("{}", 1e21)), "1e21");
    }

    #[test]
    fn sha256_of_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x");
        std::fs::write(&p, b"abc").unwrap();
        assert_eq!(
            sha256_file(&p).unwrap(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(sha256_bytes(b"abc"), sha256_file(&p).unwrap());
        // a device, a folder or a link to a device is refused at once, never read
        let link = dir.path().join("zero.bpk");
        std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
        for refused in [Path::new("/dev/zero"), dir.path(), link.as_path()] {
            let e = sha256_file(refused).unwrap_err();
            assert_eq!(
                e.kind(),
                std::io::ErrorKind::InvalidInput,
                "{refused:?}: {e}"
            );
        }
    }
}
