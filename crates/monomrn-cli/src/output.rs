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

/// Writes `bytes` to what `path` names ([`ssc_core::atomic::write_atomic`]: a file replaced atomically, a link
/// written through, a FIFO or device as a stream), the error naming the file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    ssc_core::atomic::write_atomic(path, bytes)
        .with_context(|| format!("writing {}", path.display()))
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
