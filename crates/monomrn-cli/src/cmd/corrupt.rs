//! Image corruptions of the ImageNet-C lineage (brightness, fog, motion blur) and RoboDepth's darkness.
//! `monomrn corrupt`.

use std::path::PathBuf;

use anyhow::Context;
use ssc_synth::corrupt::{
    CorruptOptions, Corruption, NamedLevels, OutputFormat, Severity, SeveritySpec, corrupt,
    encode_image, read_rgb,
};

use crate::guard::Guard;
use crate::output::write_atomic;

/// Flags of `monomrn corrupt`.
#[derive(clap::Args)]
#[command(after_help = "Examples:\n  \
    monomrn corrupt --kind dark --severity strong room.png room_dark.png\n  \
    monomrn corrupt --kind motion-blur --severity 3 --angle 20 room.png room_blur.png\n  \
    monomrn corrupt --kind fog --severity weak --seed 7 street.jpg street_fog.png")]
pub struct Args {
    /// The corruption: brightness, fog, motion-blur or dark.
    #[arg(long, value_name = "KIND")]
    pub kind: Corruption,
    /// Severity 1..5, or `weak` / `strong` (see --weak-severity, --strong-severity).
    #[arg(long, value_name = "1..5|weak|strong")]
    pub severity: SeveritySpec,
    /// Motion-blur direction in degrees (0 = along +x); default: random in [-45, 45) from --seed.
    #[arg(long, value_name = "DEG", allow_negative_numbers = true, value_parser = super::parse::degrees)]
    pub angle: Option<f64>,
    /// Seed of all randomness (fog fractal, blur angle, darkness noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub levels: LevelArgs,
    /// Input image (PNG or JPEG, at least 32x32).
    pub input: PathBuf,
    /// Output image (.png or .jpg); written atomically.
    pub output: PathBuf,
}

/// The severities that the named levels `weak` and `strong` stand for (shared by `corrupt` and `robustness`).
#[derive(clap::Args)]
pub struct LevelArgs {
    /// The severity that `weak` stands for.
    #[arg(long, default_value_t = 2, value_name = "1..5", value_parser = clap::value_parser!(u8).range(1..=5))]
    pub weak_severity: u8,
    /// The severity that `strong` stands for.
    #[arg(long, default_value_t = 5, value_name = "1..5", value_parser = clap::value_parser!(u8).range(1..=5))]
    pub strong_severity: u8,
}

impl LevelArgs {
    /// The named levels, each checked to be a severity in 1..5.
    pub fn resolve(&self) -> anyhow::Result<NamedLevels> {
        Ok(NamedLevels {
            weak: Severity::new(self.weak_severity).context("--weak-severity")?,
            strong: Severity::new(self.strong_severity).context("--strong-severity")?,
        })
    }
}

impl Args {
    /// The flag combination clap's attributes cannot express.
    pub fn usage_error(&self) -> Option<String> {
        (self.angle.is_some() && self.kind != Corruption::MotionBlur).then(|| {
            format!(
                "--angle applies only to --kind motion-blur, not {}",
                self.kind
            )
        })
    }
}

/// Runs `monomrn corrupt`: reads, corrupts and writes (clap and [`Args::usage_error`] checked the flags).
pub fn run(args: Args) -> anyhow::Result<()> {
    let kind = args.kind;
    let levels = args.levels.resolve()?;
    let severity = args.severity.resolve(&levels);
    Guard::new()
        .reads("the input image", &args.input)
        .writes("the output", Some(&args.output))
        .check()?;
    let format = OutputFormat::from_path(&args.output)?;
    let image = read_rgb(&args.input)?;
    let options = CorruptOptions {
        seed: args.seed,
        angle_deg: args.angle,
    };
    let out = corrupt(&image, kind, severity, &options)?;
    let bytes =
        encode_image(&out, format).with_context(|| format!("writing {}", args.output.display()))?;
    write_atomic(&args.output, &bytes)?;
    Ok(())
}
