//! Reading input files with a bound: only regular files, and at most the bytes their format can sensibly
//! hold. A FIFO named as an image would otherwise block a reader forever, and `/dev/zero` named as a config
//! would be read until memory runs out.

use std::io::{self, Read};
use std::path::Path;

/// Largest text input (configs, poses, calibration files).
pub const MAX_TEXT_BYTES: u64 = 1 << 20;
/// Largest encoded image or depth map.
pub const MAX_IMAGE_BYTES: u64 = 256 << 20;
/// Largest label volume, `.bin` or `.label` file.
pub const MAX_VOLUME_BYTES: u64 = 1 << 30;
/// Largest `.npy` array or checkpoint.
pub const MAX_ARRAY_BYTES: u64 = 8 << 30;

/// The bytes of the regular file `path`, refused when it is something else (a FIFO, a device, a folder) or
/// holds more than `max_bytes`.
///
/// # Errors
/// The I/O error, or `InvalidInput` / `InvalidData` saying which bound was crossed.
pub fn read_capped(path: &Path, max_bytes: u64) -> io::Result<Vec<u8>> {
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "not a regular file",
        ));
    }
    let too_big = || {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("larger than the {max_bytes} bytes this kind of file may hold"),
        )
    };
    if meta.len() > max_bytes {
        return Err(too_big());
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    // `take`: the file may grow between the size check and the read.
    std::fs::File::open(path)?
        .take(max_bytes + 1)
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_big());
    }
    Ok(bytes)
}

/// [`read_capped`] as UTF-8 text of at most [`MAX_TEXT_BYTES`].
///
/// # Errors
/// As [`read_capped`], or `InvalidData` for text that is not UTF-8.
pub fn read_text(path: &Path) -> io::Result<String> {
    String::from_utf8(read_capped(path, MAX_TEXT_BYTES)?)
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))
}

/// An image file of at most [`MAX_IMAGE_BYTES`], decoded (the format from its content).
///
/// # Errors
/// The read error (as [`image::ImageError::IoError`]) or the decoder's.
pub fn read_image(path: &Path) -> image::ImageResult<image::DynamicImage> {
    let bytes = read_capped(path, MAX_IMAGE_BYTES).map_err(image::ImageError::IoError)?;
    image::load_from_memory(&bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn special_and_oversized_files_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let e = read_capped(Path::new("/dev/zero"), MAX_TEXT_BYTES).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput, "{e}");
        let e = read_capped(dir.path(), MAX_TEXT_BYTES).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput, "{e}");
        #[cfg(unix)]
        {
            // A FIFO with no writer: opening it would block; it is refused before that.
            let fifo = dir.path().join("fifo");
            let made = std::process::Command::new("mkfifo").arg(&fifo).status();
            if made.is_ok_and(|s| s.success()) {
                let e = read_capped(&fifo, MAX_TEXT_BYTES).unwrap_err();
                assert_eq!(e.kind(), io::ErrorKind::InvalidInput, "{e}");
            }
        }
        let big = dir.path().join("big");
        std::fs::write(&big, vec![b'x'; 11]).unwrap();
        assert_eq!(
            read_capped(&big, 10).unwrap_err().kind(),
            io::ErrorKind::InvalidData
        );
        assert_eq!(read_capped(&big, 11).unwrap().len(), 11);
    }
}
