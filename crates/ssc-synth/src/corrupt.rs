//! Image corruptions for MonoMRN's robustness analysis (arXiv:2507.17661 Sec. 4.5, "Robustness Analysis"):
//! darkness and motion blur indoors, brightness and fog outdoors, each at a weak and a strong level.
//!
//! The paper names the disturbances but not their formulas, so we follow the lineage it cites: brightness, fog
//! and motion blur are those of ImageNet-C as packaged by `imagecorruptions` 1.1.2 (the same constants and
//! arithmetic), darkness is RoboDepth's `low_light` (a gamma-2 stretch into `[0, c]` followed by Poisson-Gaussian
//! sensor noise). Every corruption has the five severities of that lineage; `weak` and `strong` are named
//! severities ([`NamedLevels`], default 2 and 5).
//!
//! Like the Python originals, every corruption computes in `f64` and converts back to 8 bits by truncation
//! (`np.uint8` of a value clipped to `[0, 255]`); see [`quantize_truncate`]. Randomness (the fog's plasma
//! fractal, the blur angle, the darkness noise) comes from a [`rand_chacha::ChaCha8Rng`] seeded by the caller, so
//! a run is reproducible; it cannot reproduce numpy's random streams, so fog and darkness are checked against
//! their constants and statistics while brightness and a fixed-angle motion blur are checked pixel by pixel
//! against the package's own outputs (`fixtures/corrupt/`, see its README).

mod brightness;
mod dark;
mod fog;
mod io;
mod motion_blur;

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use image::RgbImage;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub use brightness::{BRIGHTNESS_SHIFT, brightness};
pub use dark::{
    DARK_CEILING, DARK_GAUSSIAN_SIGMA, DARK_PHOTONS, dark, dark_stretch, poisson_gaussian_noise,
};
pub use fog::{FOG_PARAMS, fog, fog_with_map, plasma_fractal};
pub use io::{JPEG_QUALITY, OutputFormat, encode_image, read_rgb};
pub use motion_blur::{
    MOTION_BLUR_MAX_ANGLE_DEG, MOTION_BLUR_PARAMS, motion_blur, motion_blur_kernel,
};

/// The four disturbances of MonoMRN's robustness analysis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Corruption {
    /// HSV value + c (outdoor "intense lighting").
    Brightness,
    /// Plasma-fractal haze (outdoor).
    Fog,
    /// One-sided Gaussian smear along a line (indoor camera motion).
    MotionBlur,
    /// Low light with sensor noise (indoor).
    Dark,
}

impl Corruption {
    /// Every corruption, in the order of the command line's help.
    pub const ALL: [Corruption; 4] = [
        Corruption::Brightness,
        Corruption::Fog,
        Corruption::MotionBlur,
        Corruption::Dark,
    ];

    /// The command-line name (`motion-blur`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Corruption::Brightness => "brightness",
            Corruption::Fog => "fog",
            Corruption::MotionBlur => "motion-blur",
            Corruption::Dark => "dark",
        }
    }
}

impl fmt::Display for Corruption {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Corruption {
    type Err = CorruptionError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Corruption::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| CorruptionError::UnknownKind { name: s.to_owned() })
    }
}

/// Errors of the corruption module: bad parameters and unreadable or unwritable images.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CorruptionError {
    /// A corruption name that is not one of [`Corruption::ALL`].
    #[error("unknown corruption kind {name:?} (expected brightness, fog, motion-blur or dark)")]
    UnknownKind {
        /// The name given.
        name: String,
    },
    /// A severity outside `1..=5` or a word other than `weak`/`strong`.
    #[error("severity {given:?} is out of range (expected 1..5, weak or strong)")]
    BadSeverity {
        /// The severity as given.
        given: String,
    },
    /// An angle that is not a finite number of degrees.
    #[error("motion-blur angle {angle_deg} is not a finite number of degrees")]
    BadAngle {
        /// The angle given, in degrees.
        angle_deg: f64,
    },
    /// The input file could not be read.
    #[error("reading {path}")]
    Read {
        /// The input file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The input file is not an image the `image` crate decodes (PNG or JPEG).
    #[error("{path} cannot be decoded as a PNG or JPEG image")]
    Decode {
        /// The input file.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: image::ImageError,
    },
    /// The image is too small for the corruption (the package requires at least 32 x 32 pixels).
    #[error("{path} is {width}x{height} pixels; corruptions need at least {min}x{min}")]
    TooSmall {
        /// The input file.
        path: PathBuf,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// The minimum side, [`MIN_SIDE_PX`].
        min: u32,
    },
    /// The output name has an extension other than `.png`, `.jpg` or `.jpeg`.
    #[error("{path}: output must end in .png, .jpg or .jpeg")]
    UnknownOutputFormat {
        /// The output file.
        path: PathBuf,
    },
    /// Encoding the output image failed.
    #[error("encoding {format:?}")]
    Encode {
        /// The output format.
        format: OutputFormat,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
}

/// Smallest image side accepted, as in `imagecorruptions.corrupt` ("width and height must be at least 32").
pub const MIN_SIDE_PX: u32 = 32;

/// Number of severities in the ImageNet-C lineage.
pub const SEVERITY_COUNT: u8 = 5;

/// A severity level `1..=5` (1 mildest).
///
/// # Invariant
/// `1 <= level <= SEVERITY_COUNT`; built only through [`Severity::new`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Severity(u8);

impl Severity {
    /// The severity `level`, or [`CorruptionError::BadSeverity`] outside `1..=5`.
    ///
    /// # Errors
    /// If `level` is 0 or above [`SEVERITY_COUNT`].
    pub fn new(level: u8) -> Result<Self, CorruptionError> {
        if (1..=SEVERITY_COUNT).contains(&level) {
            Ok(Severity(level))
        } else {
            Err(CorruptionError::BadSeverity {
                given: level.to_string(),
            })
        }
    }

    /// The level, `1..=5`.
    pub fn level(self) -> u8 {
        self.0
    }

    /// Zero-based index into the five-entry constant tables.
    pub fn index(self) -> usize {
        usize::from(self.0 - 1)
    }
}

/// The severities that the names `weak` and `strong` stand for.
///
/// The paper shows a weak and a strong level per disturbance but not which severities they are; the default is
/// 2 (weak) and 5 (strong, the lineage's maximum), configurable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NamedLevels {
    /// The severity of `weak`.
    pub weak: Severity,
    /// The severity of `strong`.
    pub strong: Severity,
}

impl Default for NamedLevels {
    fn default() -> Self {
        NamedLevels {
            weak: Severity(2),
            strong: Severity(5),
        }
    }
}

/// A severity as written on a command line: a number or a named level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeveritySpec {
    /// An explicit level.
    Level(Severity),
    /// [`NamedLevels::weak`].
    Weak,
    /// [`NamedLevels::strong`].
    Strong,
}

impl SeveritySpec {
    /// The severity this spec stands for under `levels`.
    pub fn resolve(self, levels: &NamedLevels) -> Severity {
        match self {
            SeveritySpec::Level(s) => s,
            SeveritySpec::Weak => levels.weak,
            SeveritySpec::Strong => levels.strong,
        }
    }
}

impl FromStr for SeveritySpec {
    type Err = CorruptionError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "weak" => Ok(SeveritySpec::Weak),
            "strong" => Ok(SeveritySpec::Strong),
            _ => s
                .parse::<u8>()
                .ok()
                .and_then(|level| Severity::new(level).ok())
                .map(SeveritySpec::Level)
                .ok_or_else(|| CorruptionError::BadSeverity {
                    given: s.to_owned(),
                }),
        }
    }
}

/// Options shared by all corruptions (default: seed 0, random angle).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CorruptOptions {
    /// Seed of the [`ChaCha8Rng`] that draws all randomness.
    pub seed: u64,
    /// Motion-blur direction in degrees, `imagecorruptions`' convention: at 0 each pixel averages the pixels
    /// to its right (+x), at 90 those below it (+y); `None` draws it uniformly in
    /// ±[`MOTION_BLUR_MAX_ANGLE_DEG`].
    pub angle_deg: Option<f64>,
}

/// Applies `kind` at `severity` to `image`; all randomness comes from `options.seed`.
///
/// # Errors
/// [`CorruptionError::BadAngle`] for a non-finite angle.
pub fn corrupt(
    image: &RgbImage,
    kind: Corruption,
    severity: Severity,
    options: &CorruptOptions,
) -> Result<RgbImage, CorruptionError> {
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    Ok(match kind {
        Corruption::Brightness => brightness(image, severity),
        Corruption::Fog => fog(image, severity, &mut rng),
        Corruption::Dark => dark(image, severity, &mut rng),
        Corruption::MotionBlur => {
            let angle_deg = match options.angle_deg {
                Some(a) if a.is_finite() => a,
                Some(a) => return Err(CorruptionError::BadAngle { angle_deg: a }),
                None => motion_blur::random_angle_deg(&mut rng),
            };
            motion_blur(image, severity, angle_deg)
        }
    })
}

/// Converts a value on the 0..255 scale to 8 bits as `np.uint8(np.clip(v, 0, 255))` does: clip, then truncate
/// towards zero. The originals quantise this way, so rounding instead would shift every pixel by half a level.
pub fn quantize_truncate(v: f64) -> u8 {
    // NaN cannot reach here (inputs are finite 8-bit values and the constants are finite); map it to 0 anyway.
    if v.is_nan() {
        0
    } else {
        v.clamp(0.0, 255.0) as u8
    }
}

/// Test helpers shared by the corruption submodules.
#[cfg(test)]
pub(crate) mod test_support {
    use std::path::PathBuf;

    use image::RgbImage;

    /// Path of a file under `fixtures/corrupt/`.
    pub fn fixture(name: &str) -> PathBuf {
        PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../fixtures/corrupt"
        ))
        .join(name)
    }

    /// Loads a fixture PNG as RGB.
    pub fn load(name: &str) -> RgbImage {
        image::open(fixture(name)).expect("fixture image").to_rgb8()
    }

    /// Mean and max absolute difference in grey levels between two same-sized images.
    pub fn diff(a: &RgbImage, b: &RgbImage) -> (f64, u8) {
        assert_eq!(a.dimensions(), b.dimensions());
        let mut sum = 0u64;
        let mut max = 0u8;
        for (x, y) in a.as_raw().iter().zip(b.as_raw()) {
            let d = x.abs_diff(*y);
            sum += u64::from(d);
            max = max.max(d);
        }
        (sum as f64 / a.as_raw().len() as f64, max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kind_names_round_trip_and_unknown_is_an_error() {
        for kind in Corruption::ALL {
            assert_eq!(kind.name().parse::<Corruption>().unwrap(), kind);
        }
        assert!(matches!(
            "snow".parse::<Corruption>(),
            Err(CorruptionError::UnknownKind { .. })
        ));
        assert!("motion_blur".parse::<Corruption>().is_err());
    }

    #[test]
    fn severity_spec_parses_numbers_and_names() {
        let levels = NamedLevels::default();
        assert_eq!(
            "3".parse::<SeveritySpec>()
                .unwrap()
                .resolve(&levels)
                .level(),
            3
        );
        assert_eq!(
            "weak"
                .parse::<SeveritySpec>()
                .unwrap()
                .resolve(&levels)
                .level(),
            2
        );
        assert_eq!(
            "strong"
                .parse::<SeveritySpec>()
                .unwrap()
                .resolve(&levels)
                .level(),
            5
        );
        let custom = NamedLevels {
            weak: Severity::new(1).unwrap(),
            strong: Severity::new(4).unwrap(),
        };
        assert_eq!(SeveritySpec::Strong.resolve(&custom).level(), 4);
        for bad in ["0", "6", "-1", "2.5", "medium", ""] {
            assert!(
                bad.parse::<SeveritySpec>().is_err(),
                "{bad:?} must be rejected"
            );
        }
        assert_eq!(Severity::new(5).unwrap().index(), 4);
    }

    #[test]
    fn quantize_truncates_like_np_uint8() {
        assert_eq!(quantize_truncate(254.999), 254);
        assert_eq!(quantize_truncate(-3.0), 0);
        assert_eq!(quantize_truncate(300.0), 255);
        assert_eq!(quantize_truncate(f64::NAN), 0);
    }

    #[test]
    fn same_seed_same_output_and_bad_angle_rejected() {
        let img = RgbImage::from_fn(40, 36, |x, y| {
            image::Rgb([(x * 6) as u8, (y * 7) as u8, 90])
        });
        let s = Severity::new(3).unwrap();
        for kind in Corruption::ALL {
            let opts = CorruptOptions {
                seed: 7,
                angle_deg: None,
            };
            let a = corrupt(&img, kind, s, &opts).unwrap();
            let b = corrupt(&img, kind, s, &opts).unwrap();
            assert_eq!(a, b, "{kind} must be deterministic for a seed");
            assert_eq!(a.dimensions(), img.dimensions());
        }
        let opts = CorruptOptions {
            seed: 7,
            angle_deg: Some(f64::NAN),
        };
        assert!(corrupt(&img, Corruption::MotionBlur, s, &opts).is_err());
    }
}
