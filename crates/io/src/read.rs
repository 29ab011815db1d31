//! Reading inputs with a size limit: every config, scenario, plan, checkpoint file and weight
//! file cgd reads goes through [`read_limited`] or [`read_to_string_limited`], which refuse at
//! once, before reading a byte, anything that is not a regular file (a device such as
//! `/dev/zero`, a FIFO, a folder) or whose size is over the limit, and read through
//! [`Read::take`] so that a file growing while it is read cannot exceed it either.

use std::fs::File;
use std::io::{Error, ErrorKind, Read};
use std::path::Path;

/// Most bytes a config, scenario file, checkpoint.json or envelope.json may have (64 MiB; the
/// shipped ones are a few kB).
pub const MAX_INPUT_BYTES: u64 = 64 << 20;

/// Most bytes a large input may have (2 GiB): a weight file, a plans array (`cgd check` of a
/// table's `plans/ROW.json`) or a recorded-queries file.
pub const MAX_DATA_BYTES: u64 = 2 << 30;

/// `bytes` for messages: `64 MiB`, `2 GiB`, `512 B`.
fn shown(bytes: u64) -> String {
    match bytes {
        b if b >= 1 << 30 && b % (1 << 30) == 0 => format!("{} GiB", b >> 30),
        b if b >= 1 << 20 && b % (1 << 20) == 0 => format!("{} MiB", b >> 20),
        b => format!("{b} bytes"),
    }
}

/// The bytes of the regular file `path`, at most `max_bytes` of them. Refused at once, with
/// an error whose message says why (the caller names the file): a path that is not a regular
/// file (kind `InvalidInput`), a file over the limit (kind `FileTooLarge`); a missing file is
/// the system's `NotFound`.
pub fn read_limited(path: &Path, max_bytes: u64) -> std::io::Result<Vec<u8>> {
    let metadata = regular_file_metadata(path)?;
    let too_large = || {
        Error::new(
            ErrorKind::FileTooLarge,
            format!(
                "the file is over the {} this input may have",
                shown(max_bytes)
            ),
        )
    };
    if metadata.len() > max_bytes {
        return Err(too_large());
    }
    let file = File::open(path)?;
    let mut bytes = Vec::with_capacity(metadata.len() as usize);
    file.take(max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_large());
    }
    Ok(bytes)
}

/// The metadata of `path` (a symbolic link followed) when it is a regular file; refused at
/// once, kind `InvalidInput`, when it is a folder, a device such as `/dev/zero`, a FIFO or a
/// socket. Decided on the path before anything opens it: opening a FIFO blocks until a writer
/// comes, and reading a device may never end.
pub fn regular_file_metadata(path: &Path) -> std::io::Result<std::fs::Metadata> {
    let metadata = std::fs::metadata(path)?;
    if !metadata.is_file() {
        let what = if metadata.is_dir() {
            "a folder"
        } else {
            "a device, FIFO or socket"
        };
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!("not a regular file ({what}): give a file"),
        ));
    }
    Ok(metadata)
}

/// [`read_limited`] as UTF-8 text (kind `InvalidData` when it is not).
pub fn read_to_string_limited(path: &Path, max_bytes: u64) -> std::io::Result<String> {
    String::from_utf8(read_limited(path, max_bytes)?).map_err(|e| {
        Error::new(
            ErrorKind::InvalidData,
            format!(
                "not UTF-8 text (byte {} is not)",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_folders_and_large_files_are_refused_at_once() {
        let started = std::time::Instant::now();
        let e = read_limited(Path::new("/dev/zero"), MAX_DATA_BYTES).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::InvalidInput, "{e}");
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let e = read_limited(dir.path(), 10).unwrap_err();
        assert!(e.to_string().contains("a folder"), "{e}");
        let big = dir.path().join("big");
        // sparse: a large size, no bytes on disk
        File::create(&big).unwrap().set_len(1 << 40).unwrap();
        let e = read_limited(&big, MAX_DATA_BYTES).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::FileTooLarge, "{e}");
        assert!(e.to_string().contains("2 GiB"), "{e}");
        assert!(started.elapsed().as_secs_f64() < 1.0);
        let small = dir.path().join("small");
        std::fs::write(&small, "héllo").unwrap();
        assert_eq!(read_to_string_limited(&small, 6).unwrap(), "héllo");
        assert_eq!(
            read_limited(&small, 5).unwrap_err().kind(),
            ErrorKind::FileTooLarge
        );
        std::fs::write(&small, [b'a', 0xff]).unwrap();
        let e = read_to_string_limited(&small, 10).unwrap_err();
        assert!(e.to_string().contains("not UTF-8"), "{e}");
        let e = read_limited(&dir.path().join("none"), 10).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::NotFound);
    }

    #[cfg(unix)]
    #[test]
    fn a_fifo_is_refused_without_waiting_for_a_writer() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("pipe");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(made.success());
        let e = read_to_string_limited(&fifo, MAX_INPUT_BYTES).unwrap_err();
        assert!(e.to_string().contains("FIFO"), "{e}");
    }
}
