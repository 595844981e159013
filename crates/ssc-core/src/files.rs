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

/// An image file of at most [`MAX_IMAGE_BYTES`], decoded by [`decode_image`].
///
/// # Errors
/// The read error (as [`image::ImageError::IoError`]) or [`decode_image`]'s.
pub fn read_image(path: &Path) -> image::ImageResult<image::DynamicImage> {
    decode_image(&read_capped(path, MAX_IMAGE_BYTES).map_err(image::ImageError::IoError)?)
}

/// An encoded image decoded, the format from its content; a JPEG must be whole ([`jpeg_is_complete`]).
///
/// # Errors
/// A JPEG cut short, or the decoder's error.
pub fn decode_image(bytes: &[u8]) -> image::ImageResult<image::DynamicImage> {
    if bytes.starts_with(&[0xFF, 0xD8]) && !jpeg_is_complete(bytes) {
        return Err(image::ImageError::IoError(io::Error::new(
            io::ErrorKind::UnexpectedEof,
            "the JPEG is cut short (no end-of-image marker after its last scan)",
        )));
    }
    image::load_from_memory(bytes)
}

/// Whether a JPEG stream ends: an end-of-image marker (FF D9) after the start of its last scan (FF DA).
/// The JPEG decoder fills a truncated file's missing rows with grey and reports nothing, so half a photo would
/// be trained on or scored as if whole. Neither marker can occur inside entropy-coded data (an FF byte there
/// is followed by 00 or a restart marker), and an embedded EXIF thumbnail's markers all come before the main
/// image's scans, so the last FF DA is the main image's last scan.
pub fn jpeg_is_complete(bytes: &[u8]) -> bool {
    let last = |marker: u8| bytes.windows(2).rposition(|w| w == [0xFF, marker]);
    match (last(0xDA), last(0xD9)) {
        (Some(scan), Some(end)) => end > scan,
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Half a JPEG decodes without an error in the `image` crate; here it is refused, while the whole file,
    /// and one with bytes after its end marker, decode. A truncated PNG fails in its decoder.
    #[test]
    fn images_cut_short_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let img =
            image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([x as u8 * 4, y as u8 * 5, 90]));
        for (name, format) in [
            ("a.jpg", image::ImageFormat::Jpeg),
            ("a.png", image::ImageFormat::Png),
        ] {
            let mut bytes = std::io::Cursor::new(Vec::new());
            img.write_to(&mut bytes, format).unwrap();
            let bytes = bytes.into_inner();
            let path = dir.path().join(name);
            std::fs::write(&path, &bytes).unwrap();
            assert_eq!(read_image(&path).unwrap().width(), 64, "{name}");
            let mut padded = bytes.clone();
            padded.extend_from_slice(&[0; 16]);
            std::fs::write(&path, &padded).unwrap();
            assert_eq!(
                read_image(&path).unwrap().width(),
                64,
                "{name} with padding"
            );
            std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
            let e = read_image(&path).unwrap_err();
            if format == image::ImageFormat::Jpeg {
                assert!(e.to_string().contains("cut short"), "{e}");
            }
        }
    }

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
