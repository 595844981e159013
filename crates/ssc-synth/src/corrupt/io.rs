//! Reading the input image and encoding the corrupted one; the caller writes the bytes atomically.

use std::io::Cursor;
use std::path::Path;

use image::{ImageFormat, RgbImage};

use super::{CorruptionError, MIN_SIDE_PX};

/// Formats that `monomrn corrupt` writes, chosen by the output's extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputFormat {
    /// Lossless; the default for experiments.
    Png,
    /// JPEG at [`JPEG_QUALITY`].
    Jpeg,
}

/// JPEG quality for corrupted outputs; high so that compression artefacts stay small next to the corruption.
pub const JPEG_QUALITY: u8 = 95;

impl OutputFormat {
    /// The format named by `path`'s extension (`.png`, `.jpg`, `.jpeg`, any case).
    ///
    /// # Errors
    /// [`CorruptionError::UnknownOutputFormat`] for any other extension.
    pub fn from_path(path: &Path) -> Result<Self, CorruptionError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("png") => Ok(OutputFormat::Png),
            Some("jpg" | "jpeg") => Ok(OutputFormat::Jpeg),
            _ => Err(CorruptionError::UnknownOutputFormat {
                path: path.to_owned(),
            }),
        }
    }
}

/// Reads `path` as an 8-bit RGB image (grey and RGBA inputs are converted, alpha dropped, as
/// `imagecorruptions` stacks grey to three channels).
///
/// # Errors
/// [`CorruptionError::Read`], [`CorruptionError::Decode`], or [`CorruptionError::TooSmall`] under 32 pixels a side.
pub fn read_rgb(path: &Path) -> Result<RgbImage, CorruptionError> {
    let bytes =
        ssc_core::files::read_capped(path, ssc_core::files::MAX_IMAGE_BYTES).map_err(|source| {
            CorruptionError::Read {
                path: path.to_owned(),
                source,
            }
        })?;
    let img = ssc_core::files::decode_image(&bytes)
        .map_err(|source| CorruptionError::Decode {
            path: path.to_owned(),
            source,
        })?
        .to_rgb8();
    if img.width() < MIN_SIDE_PX || img.height() < MIN_SIDE_PX {
        return Err(CorruptionError::TooSmall {
            path: path.to_owned(),
            width: img.width(),
            height: img.height(),
            min: MIN_SIDE_PX,
        });
    }
    Ok(img)
}

/// Encodes `image` in `format`.
///
/// # Errors
/// [`CorruptionError::Encode`] if the encoder fails.
pub fn encode_image(image: &RgbImage, format: OutputFormat) -> Result<Vec<u8>, CorruptionError> {
    let mut buf = Cursor::new(Vec::new());
    let result = match format {
        OutputFormat::Png => image.write_to(&mut buf, ImageFormat::Png),
        OutputFormat::Jpeg => {
            let encoder =
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, JPEG_QUALITY);
            image.write_with_encoder(encoder)
        }
    };
    result.map_err(|source| CorruptionError::Encode { format, source })?;
    Ok(buf.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let img = RgbImage::from_fn(33, 40, |x, y| image::Rgb([x as u8, y as u8, 7]));
        let bytes =
            encode_image(&img, OutputFormat::from_path(Path::new("a.PNG")).unwrap()).unwrap();
        let path = dir.path().join("a.png");
        std::fs::write(&path, bytes).unwrap();
        assert_eq!(read_rgb(&path).unwrap(), img);

        assert!(matches!(
            OutputFormat::from_path(Path::new("a.bmp")),
            Err(CorruptionError::UnknownOutputFormat { .. })
        ));
        let junk = dir.path().join("junk.png");
        std::fs::write(&junk, b"not an image").unwrap();
        assert!(matches!(
            read_rgb(&junk),
            Err(CorruptionError::Decode { .. })
        ));
        assert!(matches!(
            read_rgb(&dir.path().join("missing.png")),
            Err(CorruptionError::Read { .. })
        ));
        let small = dir.path().join("small.png");
        std::fs::write(
            &small,
            encode_image(&RgbImage::new(31, 64), OutputFormat::Png).unwrap(),
        )
        .unwrap();
        assert!(matches!(
            read_rgb(&small),
            Err(CorruptionError::TooSmall { width: 31, .. })
        ));
        assert!(!encode_image(&img, OutputFormat::Jpeg).unwrap().is_empty());
    }
}
