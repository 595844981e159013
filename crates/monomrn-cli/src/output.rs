//! Shared output plumbing for every subcommand: logging to stderr, atomic file writes, JSON reports.

use std::ffi::OsString;
use std::io;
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

/// Moves the files `names` of the folder `stage` into the existing folder `dir` as one set: the earlier files
/// of those names, and of every name in `owned` (what an earlier run of the command may have left, such as a
/// KITTI run's `prediction.label`), are set aside first and deleted only once every new file is in place. A
/// failed move puts the old set back, so `dir` never holds a mix of two runs. Other files in `dir` are left
/// alone. `stage` must be on `dir`'s file system (a sibling folder).
///
/// # Errors
/// A name that is a folder in `dir` (refused before anything moves), or the failed move, after the rollback.
pub fn replace_file_set(
    stage: &Path,
    dir: &Path,
    names: &[OsString],
    owned: &[&str],
) -> anyhow::Result<()> {
    replace_file_set_with(stage, dir, names, owned, &mut |from, to| {
        std::fs::rename(from, to)
    })
}

/// [`replace_file_set`] with the rename to use, so that a test can make one fail.
fn replace_file_set_with(
    stage: &Path,
    dir: &Path,
    names: &[OsString],
    owned: &[&str],
    rename: &mut dyn FnMut(&Path, &Path) -> io::Result<()>,
) -> anyhow::Result<()> {
    let mut replaced: Vec<OsString> = names.to_vec();
    for name in owned {
        if !replaced.iter().any(|n| n == name) {
            replaced.push(OsString::from(name));
        }
    }
    replaced.retain(|name| dir.join(name).symlink_metadata().is_ok());
    if let Some(folder) = replaced.iter().map(|n| dir.join(n)).find(|p| p.is_dir()) {
        anyhow::bail!(
            "{} is a folder where this command writes a file; move it away",
            folder.display()
        );
    }
    let parent = stage.parent().unwrap_or(Path::new("."));
    let old = tempfile::Builder::new()
        .prefix(".monomrn-old-")
        .tempdir_in(parent)
        .with_context(|| {
            format!(
                "creating a folder for the replaced files in {}",
                parent.display()
            )
        })?;
    let (mut set_aside, mut placed) = (Vec::new(), Vec::new());
    let mut moves = || -> anyhow::Result<()> {
        for name in &replaced {
            let from = dir.join(name);
            rename(&from, &old.path().join(name))
                .with_context(|| format!("setting {} aside", from.display()))?;
            set_aside.push(name);
        }
        for name in names {
            let to = dir.join(name);
            rename(&stage.join(name), &to).with_context(|| format!("writing {}", to.display()))?;
            placed.push(name);
        }
        Ok(())
    };
    let outcome = moves();
    if outcome.is_err() {
        for name in placed.iter().rev() {
            let _ = rename(&dir.join(name), &stage.join(name));
        }
        for name in set_aside.iter().rev() {
            let _ = rename(&old.path().join(name), &dir.join(name));
        }
    }
    outcome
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

#[cfg(test)]
mod tests {
    use super::*;

    fn files(dir: &Path) -> Vec<(String, String)> {
        let mut v: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                let text = std::fs::read_to_string(e.path()).unwrap_or_default();
                (e.file_name().to_string_lossy().into_owned(), text)
            })
            .collect();
        v.sort();
        v
    }

    /// A move that fails at any point leaves the earlier set exactly as it was; when none fails, the new set
    /// replaces it, an owned leftover of the earlier run is gone, and the user's own file stays.
    #[test]
    fn a_file_set_is_replaced_whole_or_not_at_all() {
        let names: Vec<OsString> = ["a.npy", "b.png"].map(OsString::from).to_vec();
        let owned = ["a.npy", "b.png", "c.label"];
        let moves = 3 + names.len(); // three old files set aside, then the new ones
        for fail_at in 0..=moves {
            let root = tempfile::tempdir().unwrap();
            let (stage, dir) = (root.path().join("stage"), root.path().join("out"));
            std::fs::create_dir_all(&stage).unwrap();
            std::fs::create_dir_all(&dir).unwrap();
            for (name, text) in [("a.npy", "old a"), ("b.png", "old b"), ("c.label", "old c")] {
                std::fs::write(dir.join(name), text).unwrap();
            }
            std::fs::write(dir.join("mine.txt"), "user").unwrap();
            std::fs::write(stage.join("a.npy"), "new a").unwrap();
            std::fs::write(stage.join("b.png"), "new b").unwrap();
            let before = files(&dir);
            let mut calls = 0;
            let outcome = replace_file_set_with(&stage, &dir, &names, &owned, &mut |from, to| {
                calls += 1;
                if calls == fail_at + 1 && fail_at < moves {
                    return Err(io::Error::other("injected failure"));
                }
                std::fs::rename(from, to)
            });
            if fail_at < moves {
                assert!(
                    outcome.is_err(),
                    "failure at move {fail_at} was not reported"
                );
                assert_eq!(files(&dir), before, "failure at move {fail_at}");
            } else {
                outcome.unwrap();
                let after: Vec<(String, String)> =
                    [("a.npy", "new a"), ("b.png", "new b"), ("mine.txt", "user")]
                        .map(|(n, t)| (n.to_string(), t.to_string()))
                        .to_vec();
                assert_eq!(files(&dir), after);
            }
            let leftovers: Vec<_> = std::fs::read_dir(root.path())
                .unwrap()
                .map(|e| e.unwrap().file_name())
                .filter(|n| n.to_string_lossy().starts_with(".monomrn-old-"))
                .collect();
            assert!(leftovers.is_empty(), "{leftovers:?}");
        }
    }

    #[test]
    fn a_folder_in_place_of_an_output_file_is_refused_before_anything_moves() {
        let root = tempfile::tempdir().unwrap();
        let (stage, dir) = (root.path().join("stage"), root.path().join("out"));
        std::fs::create_dir_all(&stage).unwrap();
        std::fs::create_dir_all(dir.join("b.png")).unwrap();
        std::fs::write(dir.join("a.npy"), "old a").unwrap();
        std::fs::write(stage.join("a.npy"), "new a").unwrap();
        let names: Vec<OsString> = ["a.npy"].map(OsString::from).to_vec();
        let e = replace_file_set(&stage, &dir, &names, &["a.npy", "b.png"]).unwrap_err();
        assert!(e.to_string().contains("b.png is a folder"), "{e}");
        assert_eq!(std::fs::read_to_string(dir.join("a.npy")).unwrap(), "old a");
    }
}
