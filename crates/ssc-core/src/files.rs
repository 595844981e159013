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
        let what = not_regular(path, &meta);
        return Err(io::Error::new(io::ErrorKind::InvalidInput, what));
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

/// Why a file that is to be read cannot be: missing, not a regular file, or not readable. One test for every
/// reader and for the dataset listing, which names each problem before any sample is loaded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FileProblem {
    /// Nothing by that name, or a link to nothing.
    Missing,
    /// Something other than a regular file (or a link to one): a FIFO, a device, a socket, a folder; the text
    /// says which (`a link to /dev/zero, a device, not a regular file`).
    NotRegular(String),
    /// A regular file that cannot be opened (the I/O error's text).
    Unreadable(String),
}

impl std::fmt::Display for FileProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FileProblem::Missing => f.write_str("missing"),
            FileProblem::NotRegular(what) => f.write_str(what),
            FileProblem::Unreadable(why) => write!(f, "unreadable ({why})"),
        }
    }
}

/// What keeps `path` from being read as a regular file, if anything. Only a regular file is opened (opening a
/// FIFO would block until a writer comes); nothing is read from it.
pub fn file_problem(path: &Path) -> Option<FileProblem> {
    let meta = match std::fs::metadata(path) {
        Ok(meta) => meta,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Some(FileProblem::Missing),
        Err(e) => return Some(FileProblem::Unreadable(e.to_string())),
    };
    if !meta.is_file() {
        return Some(FileProblem::NotRegular(not_regular(path, &meta)));
    }
    std::fs::File::open(path)
        .err()
        .map(|e| FileProblem::Unreadable(e.to_string()))
}

/// `a FIFO, not a regular file`, or for a link, `a link to /dev/zero, a device, not a regular file`: what
/// `path` (whose followed metadata is `meta`) is instead of a regular file.
fn not_regular(path: &Path, meta: &std::fs::Metadata) -> String {
    let kind = if meta.is_dir() {
        "a folder"
    } else {
        special_kind(&meta.file_type())
    };
    match std::fs::read_link(path) {
        Ok(target) => format!("a link to {}, {kind}, not a regular file", target.display()),
        Err(_) => format!("{kind}, not a regular file"),
    }
}

#[cfg(unix)]
fn special_kind(t: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() || t.is_block_device() {
        "a device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "a special file"
    }
}

#[cfg(not(unix))]
fn special_kind(_: &std::fs::FileType) -> &'static str {
    "a special file"
}

/// [`read_capped`] as UTF-8 text of at most [`MAX_TEXT_BYTES`].
///
/// # Errors
/// As [`read_capped`], or `InvalidData` for text that is not UTF-8.
pub fn read_text(path: &Path) -> io::Result<String> {
    String::from_utf8(read_capped(path, MAX_TEXT_BYTES)?)
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))
}

/// Most pixels an image or depth map may have to be decoded: 40 megapixels, more than any camera these models
/// run on (KITTI's frames are 0.47, NYU's 0.31). A PNG of 12000x12000 compresses to a few hundred kilobytes and
/// would decode to gigabytes; its header is read first and it is refused before anything is allocated.
pub const MAX_IMAGE_PIXELS: u64 = 40_000_000;
/// Most bytes one decode may allocate (the `image` crate's own bound, given to every decoder).
pub const MAX_DECODE_BYTES: u64 = 512 << 20;

/// An image file of at most [`MAX_IMAGE_BYTES`], decoded by [`decode_image`].
///
/// # Errors
/// The read error (as [`image::ImageError::IoError`]) or [`decode_image`]'s.
pub fn read_image(path: &Path) -> image::ImageResult<image::DynamicImage> {
    decode_image(&read_capped(path, MAX_IMAGE_BYTES).map_err(image::ImageError::IoError)?)
}

/// The width and height a PNG file's header gives, read without decoding it; `None` for a file that is no
/// PNG (a `.npy` depth map).
///
/// # Errors
/// The I/O error of reading the header, or a PNG header the decoder refuses.
pub fn png_dimensions(path: &Path) -> image::ImageResult<Option<(u32, u32)>> {
    let mut magic = [0u8; 8];
    let n = std::fs::File::open(path)
        .and_then(|mut f| f.read(&mut magic))
        .map_err(image::ImageError::IoError)?;
    if n < 8 || magic != *b"\x89PNG\r\n\x1a\n" {
        return Ok(None);
    }
    let reader = image::ImageReader::with_format(
        io::BufReader::new(std::fs::File::open(path).map_err(image::ImageError::IoError)?),
        image::ImageFormat::Png,
    );
    reader.into_dimensions().map(Some)
}

/// An encoded image decoded, the format from its content, within [`MAX_IMAGE_PIXELS`] and
/// [`MAX_DECODE_BYTES`] (checked on the header, before the decoder allocates anything). A JPEG must be whole
/// ([`decode_jpeg`]).
///
/// # Errors
/// An image too large, a JPEG cut short, or the decoder's error.
pub fn decode_image(bytes: &[u8]) -> image::ImageResult<image::DynamicImage> {
    let format = image::guess_format(bytes)?;
    if format == image::ImageFormat::Jpeg {
        return decode_jpeg(bytes);
    }
    let (width, height) =
        image::ImageReader::with_format(io::Cursor::new(bytes), format).into_dimensions()?;
    check_pixels(width, height)?;
    let mut reader = image::ImageReader::with_format(io::Cursor::new(bytes), format);
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    reader.limits(limits);
    reader.decode()
}

/// Refuses an image of more than [`MAX_IMAGE_PIXELS`], from the size its header gives.
fn check_pixels(width: u32, height: u32) -> image::ImageResult<()> {
    let pixels = u64::from(width) * u64::from(height);
    if pixels > MAX_IMAGE_PIXELS {
        return Err(image::ImageError::IoError(io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "the image is {width}x{height} ({:.0} megapixels); at most {} are decoded",
                pixels as f64 / 1e6,
                MAX_IMAGE_PIXELS / 1_000_000
            ),
        )));
    }
    Ok(())
}

/// A JPEG decoded as RGB, refused unless its entropy-coded data is complete. The `image` crate's decoder fills
/// the rows of a file cut short with grey and reports nothing, also when the cut file was given a new
/// end-of-image marker, so half a photo would be trained on or scored as if whole.
///
/// The check: the file must carry an end-of-image marker after its last scan ([`jpeg_is_complete`]), and it
/// is decoded by the same decoder in strict mode. For a sequential JPEG (baseline or extended, every camera's
/// and every dataset's) it is decoded *without* its final marker: a complete scan ends exactly where the
/// marker begins, while a scan cut short then runs out of data before its last block, which strict mode
/// refuses. (With the marker there, the decoder would read zero bits from the marker on, without an error.) A
/// progressive JPEG is decoded with its marker, strictly.
///
/// # Errors
/// A JPEG cut short, or the decoder's error.
pub fn decode_jpeg(bytes: &[u8]) -> image::ImageResult<image::DynamicImage> {
    use zune_jpeg::errors::DecodeErrors;
    use zune_jpeg::zune_core::bytestream::ZCursor;
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;

    let cut_short = |why: String| {
        image::ImageError::IoError(io::Error::new(
            io::ErrorKind::UnexpectedEof,
            format!("the JPEG is cut short or corrupt ({why})"),
        ))
    };
    if !jpeg_is_complete(bytes) {
        return Err(cut_short(
            "no end-of-image marker after its last scan".to_string(),
        ));
    }
    let options = DecoderOptions::default()
        .set_strict_mode(true)
        .jpeg_set_out_colorspace(ColorSpace::RGB);
    let sequential = matches!(jpeg_frame_marker(bytes), Some(0xC0 | 0xC1));
    let end = bytes
        .windows(2)
        .rposition(|w| w == [0xFF, 0xD9])
        .unwrap_or(bytes.len());
    let data = if sequential { &bytes[..end] } else { bytes };
    let mut jpeg = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(data), options);
    jpeg.decode_headers()
        .map_err(|e: DecodeErrors| cut_short(e.to_string()))?;
    let info = jpeg
        .info()
        .ok_or_else(|| cut_short("no frame header".to_string()))?;
    check_pixels(u32::from(info.width), u32::from(info.height))?;
    let pixels = jpeg.decode().map_err(|e| cut_short(e.to_string()))?;
    let (width, height) = (u32::from(info.width), u32::from(info.height));
    image::RgbImage::from_raw(width, height, pixels)
        .map(image::DynamicImage::ImageRgb8)
        .ok_or_else(|| cut_short("fewer pixels than its header gives".to_string()))
}

/// The marker of a JPEG's frame header (`C0` baseline, `C1` extended sequential, `C2` progressive, ...),
/// found by walking the segments from the start, so that the frames of thumbnails inside an APP segment are
/// stepped over.
fn jpeg_frame_marker(bytes: &[u8]) -> Option<u8> {
    let mut i = 2;
    while i + 4 <= bytes.len() {
        if bytes[i] != 0xFF {
            return None;
        }
        let marker = bytes[i + 1];
        if marker == 0xFF {
            i += 1;
            continue;
        }
        if (0xC0..=0xCF).contains(&marker) && !matches!(marker, 0xC4 | 0xC8 | 0xCC) {
            return Some(marker);
        }
        i += 2 + usize::from(u16::from_be_bytes([bytes[i + 2], bytes[i + 3]]));
    }
    None
}

/// Whether a JPEG stream ends: an end-of-image marker (FF D9) after the start of its last scan (FF DA).
/// Neither marker can occur inside entropy-coded data (an FF byte there is followed by 00 or a restart
/// marker), and an embedded EXIF thumbnail's markers all come before the main image's scans, so the last FF DA
/// is the main image's last scan. A file cut short and given a new end marker passes this check; the strict
/// decode of [`decode_jpeg`] refuses it.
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

    /// Each way a file cannot be read is named: missing, a link to nothing, a FIFO (never opened), a link to a
    /// device, a folder; a regular file has no problem, and the bounded reader says the same.
    #[cfg(unix)]
    #[test]
    fn file_problems_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = |name: &str| dir.path().join(name);
        std::fs::write(p("ok.bin"), b"x").unwrap();
        std::os::unix::fs::symlink(p("nothing"), p("dangling.bin")).unwrap();
        std::os::unix::fs::symlink("/dev/zero", p("zero.bin")).unwrap();
        std::fs::create_dir(p("folder.bin")).unwrap();
        let fifo = std::process::Command::new("mkfifo")
            .arg(p("fifo.bin"))
            .status()
            .unwrap();
        assert!(fifo.success());
        let problem = |name: &str| file_problem(&p(name)).map(|e| e.to_string());
        assert_eq!(problem("ok.bin"), None);
        assert_eq!(problem("absent.bin").as_deref(), Some("missing"));
        assert_eq!(problem("dangling.bin").as_deref(), Some("missing"));
        assert_eq!(
            problem("fifo.bin").as_deref(),
            Some("a FIFO, not a regular file")
        );
        assert_eq!(
            problem("zero.bin").as_deref(),
            Some("a link to /dev/zero, a device, not a regular file")
        );
        assert_eq!(
            problem("folder.bin").as_deref(),
            Some("a folder, not a regular file")
        );
        let e = read_capped(&p("zero.bin"), 8).unwrap_err();
        assert_eq!(e.to_string(), problem("zero.bin").unwrap());
    }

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

    /// A real camera JPEG decodes to the pixels the `image` crate gives it; cut to a third and given a new
    /// end-of-image marker, it is refused (the lenient decoder returns a picture that is mostly flat grey).
    #[test]
    fn a_jpeg_cut_short_and_re_terminated_is_refused() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../fixtures/real/motorcycle_left.jpg"
        );
        let bytes = std::fs::read(path).unwrap();
        let ours = decode_image(&bytes).unwrap().to_rgb8();
        let theirs = image::load_from_memory(&bytes).unwrap().to_rgb8();
        assert!(
            ours == theirs,
            "the strict decode differs from the image crate's"
        );
        for fraction in [3, 2] {
            let mut cut = bytes[..bytes.len() / fraction].to_vec();
            cut.extend_from_slice(&[0xFF, 0xD9]);
            assert!(
                image::load_from_memory(&cut).is_ok(),
                "the lenient decoder accepts it"
            );
            let e = decode_image(&cut).unwrap_err();
            assert!(e.to_string().contains("cut short"), "{e}");
        }
    }

    /// Dimensions past the pixel bound are refused from the header, before the decoder allocates.
    #[test]
    fn images_too_large_are_refused_from_their_header() {
        let img = image::GrayImage::new(8001, 5000);
        let mut bytes = std::io::Cursor::new(Vec::new());
        img.write_to(&mut bytes, image::ImageFormat::Png).unwrap();
        let e = decode_image(&bytes.into_inner()).unwrap_err();
        assert!(e.to_string().contains("megapixels"), "{e}");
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
