//! Shared output plumbing for every subcommand: logging to stderr, atomic file writes, JSON reports.

use std::path::Path;

use anyhow::Context;

/// Installs a `tracing` subscriber on stderr; `RUST_LOG` selects the level (default `warn`).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}

/// True when the error chain holds an I/O error of kind `BrokenPipe` (stdout closed by `| head`).
pub fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|cause| {
        cause
            .downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so that a failure never
/// leaves a half-written file under the final name.
/// (One implementation for the library and the CLI: [`ssc_core::npy::write_atomic`], which also gives the file
/// normal `rw-r--r--` permissions instead of tempfile's 0600.)
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    ssc_core::npy::write_atomic(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// The path a file has or would have once created: the canonical folder plus the name, so that `a`, `./a`
/// and a symbolic link to `a` compare equal. `None` when its folder does not exist (then it names no input).
fn canonical_target(path: &Path) -> Option<std::path::PathBuf> {
    if let Ok(p) = path.canonicalize() {
        return Some(p);
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    Some(dir.canonicalize().ok()?.join(path.file_name()?))
}

/// Refuses an output (`flag` names it) that is one of the command's inputs, compared by canonical path:
/// writing it would destroy the input the command reads. Checked before anything is read or written.
///
/// # Errors
/// One line naming the flag, the file and the input it is.
pub fn refuse_overwriting_inputs(
    flag: &str,
    output: Option<&Path>,
    inputs: &[(&str, &Path)],
) -> anyhow::Result<()> {
    let Some((output, target)) = output.and_then(|o| Some((o, canonical_target(o)?))) else {
        return Ok(());
    };
    for (what, input) in inputs {
        if canonical_target(input).is_some_and(|p| p == target) {
            anyhow::bail!(
                "{flag} {} is {what}; writing it would destroy it (choose another file)",
                output.display()
            );
        }
    }
    Ok(())
}

/// Serialises `report` as pretty JSON and writes it atomically to `path`.
pub fn write_json<T: serde::Serialize>(path: &Path, report: &T) -> anyhow::Result<()> {
    let mut text = serde_json::to_string_pretty(report).context("serialising the JSON report")?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// The process's peak resident set so far, MiB (`VmHWM` of `/proc/self/status`; `None` off Linux).
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// The mask statistics as text lines: each mask's coverage (and agreement with the ground truth when known),
/// then each MRN step's active set and the MACs it ran against a dense step.
pub fn mask_report_text(report: &monomrn::mask_stats::MaskReport) -> String {
    use monomrn::mask_stats::MaskQuality;
    let quality = |name: &str, q: &MaskQuality| {
        let mut line = format!("  {name:<8} coverage {:>6.2}%", 100.0 * q.coverage);
        if let (Some(p), Some(r), Some(iou)) = (q.precision, q.recall, q.iou) {
            line.push_str(&format!(
                "  precision {:>6.2}%  recall {:>6.2}%  IoU {:>6.2}%",
                100.0 * p,
                100.0 * r,
                100.0 * iou
            ));
        }
        line + "\n"
    };
    let mut out = String::from("masks (model grid):\n");
    out.push_str(&quality("m0", &report.m0));
    for (t, s) in report.steps.iter().enumerate() {
        if t > 0 {
            out.push_str(&quality(&format!("m{t}"), &s.mask));
        }
        let fraction = 100.0 * s.dense_fraction();
        out.push_str(&format!(
            "  step {:<3} on m{t}: {:.0} active, {:.0} candidate outputs, {:.3} GMACs ({fraction:.1}% of dense)\n",
            t + 1,
            s.active,
            s.candidate_outputs,
            s.macs / 1e9,
        ));
    }
    if !report.steps.is_empty() {
        out.push_str(&quality(
            &format!("m{}", report.steps.len()),
            &report.r#final,
        ));
    }
    out
}
