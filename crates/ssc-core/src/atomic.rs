//! The workspace's one file writer: every output (label grids, dataset files, exports, reports, checkpoints,
//! the rewritten training log) goes through [`write_atomic`], so that every command writes to what the user
//! named in the same way.
//!
//! * A regular file (or a name not yet taken) is replaced atomically: the bytes go to a temporary file in the
//!   same folder, flushed to disk, then renamed over the name. A failure or a crash never leaves a
//!   half-written file under the final name, and the temporary file is removed on failure.
//! * A symbolic link is written through: the link chain is resolved to the file it names, and that file is
//!   replaced atomically; the link stays a link. (A rename onto the link's own name would replace the link
//!   with a regular file and leave the user's file as it was.)
//! * A FIFO, a character device or a socket is written as a stream, never replaced: `--json /dev/stdout`
//!   prints the report, `--json /dev/null` discards it, and a FIFO feeds the process reading it. Renaming a
//!   file over `/dev/null` would replace the system's device with a regular file.

use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// Unix permissions of every newly created file (`rw-r--r--`, what a default umask gives). A file that is
/// replaced keeps its own permissions.
pub const OUTPUT_FILE_MODE: u32 = 0o644;

/// Most symbolic links followed from a name to its file (Linux's own limit, `MAXSYMLINKS`).
const MAX_LINKS: usize = 40;

/// Writes `bytes` to what `path` names: a regular file is replaced atomically, a symbolic link is written
/// through to its target, a FIFO or device is written as a stream (see the module's documentation).
///
/// # Errors
/// The I/O error of resolving the links, or of creating, writing or renaming the temporary file; a link chain
/// longer than 40 links is refused.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    // Asked of the name itself: the kernel follows every link, `/proc/self/fd/1` to a pipe included, whose
    // target (`pipe:[N]`) is no path.
    match std::fs::metadata(path) {
        Ok(meta) if is_stream(&meta) => {
            let mut file = std::fs::OpenOptions::new().write(true).open(path)?;
            file.write_all(bytes)?;
            return file.flush();
        }
        Ok(meta) if meta.is_dir() => {
            return Err(io::Error::new(io::ErrorKind::IsADirectory, "is a folder"));
        }
        _ => {}
    }
    replace_file(&link_target(path)?, bytes)
}

/// The file a name ends at once every symbolic link on the way is followed (itself when it is no link). The
/// last target need not exist: a dangling link names the file that is created.
///
/// # Errors
/// The I/O error of reading a link, or more than 40 links in a row.
pub fn link_target(path: &Path) -> io::Result<PathBuf> {
    let mut current = path.to_path_buf();
    for _ in 0..MAX_LINKS {
        match std::fs::symlink_metadata(&current) {
            Ok(meta) if meta.file_type().is_symlink() => {
                let next = std::fs::read_link(&current)?;
                current = if next.is_absolute() {
                    next
                } else {
                    parent_of(&current).join(next)
                };
            }
            _ => return Ok(current),
        }
    }
    Err(io::Error::new(
        io::ErrorKind::InvalidInput,
        format!("more than {MAX_LINKS} symbolic links in a row"),
    ))
}

/// Whether a file is written to rather than replaced: a FIFO, a character or block device, a socket.
pub fn is_stream(meta: &std::fs::Metadata) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        let t = meta.file_type();
        t.is_fifo() || t.is_char_device() || t.is_block_device() || t.is_socket()
    }
    #[cfg(not(unix))]
    {
        let _ = meta;
        false
    }
}

/// The folder a file is in (`.` for a bare name).
fn parent_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Temporary file beside `path`, flushed to disk, renamed over it; an existing file's permissions are kept.
fn replace_file(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let mut builder = tempfile::Builder::new();
    // tempfile creates 0600 files; outputs should be readable like any file the user writes.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(
        OUTPUT_FILE_MODE,
    ));
    let mut tmp = builder.tempfile_in(parent_of(path))?;
    tmp.write_all(bytes)?;
    if let Ok(meta) = std::fs::metadata(path) {
        tmp.as_file().set_permissions(meta.permissions())?;
    }
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_regular_file_is_replaced_and_keeps_its_mode() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_atomic(&p, b"one").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"one");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
            write_atomic(&p, b"two").unwrap();
            let mode = std::fs::metadata(&p).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temporary file left");
    }

    #[cfg(unix)]
    #[test]
    fn links_are_written_through_and_devices_as_streams() {
        use std::os::unix::fs::FileTypeExt;
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("file.txt");
        std::fs::write(&file, "old").unwrap();
        // A chain of two links, the second relative.
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        std::os::unix::fs::symlink("../file.txt", sub.join("inner")).unwrap();
        let outer = dir.path().join("outer");
        std::os::unix::fs::symlink(sub.join("inner"), &outer).unwrap();
        write_atomic(&outer, b"new").unwrap();
        assert!(
            std::fs::symlink_metadata(&outer)
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert!(
            std::fs::symlink_metadata(sub.join("inner"))
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert_eq!(std::fs::read(&file).unwrap(), b"new");
        // A dangling link creates its target.
        let dangling = dir.path().join("dangling");
        std::os::unix::fs::symlink("created.txt", &dangling).unwrap();
        write_atomic(&dangling, b"made").unwrap();
        assert_eq!(
            std::fs::read(dir.path().join("created.txt")).unwrap(),
            b"made"
        );
        // /dev/null stays a device.
        write_atomic(Path::new("/dev/null"), b"gone").unwrap();
        let null = std::fs::symlink_metadata("/dev/null").unwrap();
        assert!(null.file_type().is_char_device());
        // A link loop is an error, not a hang.
        let a = dir.path().join("loop-a");
        std::os::unix::fs::symlink("loop-b", &a).unwrap();
        std::os::unix::fs::symlink("loop-a", dir.path().join("loop-b")).unwrap();
        assert!(write_atomic(&a, b"x").is_err());
    }
}
