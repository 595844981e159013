//! The output guard: every command declares each path it reads and each path it writes, and [`Guard::check`]
//! refuses, before any work starts, an output that is one of the inputs or another output.
//!
//! Two paths are one file when their canonical paths are equal (`a`, `./a` and a symbolic link to `a`) or
//! when they have the same device and inode (a hard link). A folder of inputs (a dataset's `--data`, a run
//! or study folder) is declared whole and walked, so that no file inside it can be named as an output. A
//! FIFO or a device named as an output is written as a stream and destroys nothing, so it is not compared.

use std::path::{Path, PathBuf};

use anyhow::bail;

/// The paths a command reads and writes, checked against each other by [`Guard::check`].
#[derive(Default)]
pub struct Guard {
    reads: Vec<Read>,
    writes: Vec<Write>,
}

/// A declared input: one file, or every file under a folder.
struct Read {
    /// What the command calls it in its refusal (`the checkpoint`, `a file of the dataset --data D`).
    what: String,
    path: PathBuf,
    /// A folder whose files are all inputs.
    tree: bool,
    /// The command's own folder (a run or a study): the command replaces its files itself, so only the
    /// outputs the user names are compared with them.
    own: bool,
}

/// A declared output.
struct Write {
    /// The flag that names it (`--json`), or for a file the command names itself, the flag of its folder.
    flag: String,
    path: PathBuf,
    /// Named by the user (compared with everything), or a file the command keeps in its output folder.
    user: bool,
    /// A folder that holds the outputs: no input may lie inside it.
    folder: bool,
}

/// The identity of one file: its canonical path (the folder's, plus the name, for a file not yet created) and,
/// when it exists, its device and inode.
#[derive(Clone, PartialEq, Eq)]
struct Identity {
    path: Option<PathBuf>,
    inode: Option<(u64, u64)>,
}

impl Identity {
    fn of(path: &Path) -> Self {
        let target = ssc_core::atomic::link_target(path).unwrap_or_else(|_| path.to_path_buf());
        let canonical = target.canonicalize().ok().or_else(|| {
            let dir = match target.parent() {
                Some(d) if !d.as_os_str().is_empty() => d,
                _ => Path::new("."),
            };
            Some(dir.canonicalize().ok()?.join(target.file_name()?))
        });
        Self {
            path: canonical,
            inode: std::fs::metadata(&target).ok().and_then(|m| inode(&m)),
        }
    }

    /// The identity of an existing file by its inode alone (one `stat`), for the many files of a folder.
    fn existing(path: &Path) -> Self {
        match std::fs::metadata(path).ok().and_then(|m| inode(&m)) {
            Some(ino) => Self {
                path: None,
                inode: Some(ino),
            },
            None => Self::of(path),
        }
    }

    fn same(&self, other: &Self) -> bool {
        (self.inode.is_some() && self.inode == other.inode)
            || (self.path.is_some() && self.path == other.path)
    }
}

#[cfg(unix)]
fn inode(meta: &std::fs::Metadata) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    Some((meta.dev(), meta.ino()))
}

#[cfg(not(unix))]
fn inode(_: &std::fs::Metadata) -> Option<(u64, u64)> {
    None
}

/// Folders deeper than this below a declared folder are not walked (a dataset is at most 5 levels deep).
const MAX_DEPTH: usize = 12;

impl Guard {
    /// A guard with nothing declared.
    pub fn new() -> Self {
        Self::default()
    }

    /// The command reads the file `path`.
    pub fn reads(mut self, what: impl Into<String>, path: &Path) -> Self {
        self.reads.push(Read {
            what: what.into(),
            path: path.to_path_buf(),
            tree: false,
            own: false,
        });
        self
    }

    /// [`Self::reads`] for an optional flag.
    pub fn reads_opt(self, what: impl Into<String>, path: Option<&Path>) -> Self {
        match path {
            Some(p) => self.reads(what, p),
            None => self,
        }
    }

    /// The command reads `path`, a file or every file under a folder (`score --pred DIR`).
    pub fn reads_all(mut self, what: impl Into<String>, path: &Path) -> Self {
        self.reads.push(Read {
            what: what.into(),
            path: path.to_path_buf(),
            tree: path.is_dir(),
            own: false,
        });
        self
    }

    /// The command reads the dataset under `root` (`--data`): every file in it is an input.
    pub fn reads_dataset(self, root: &Path) -> Self {
        let what = format!("a file of the dataset --data {}", root.display());
        self.reads_all(what, root)
    }

    /// The command reads the checkpoint `--checkpoint` names: the file itself, or for a run folder, every file
    /// of the run and the checkpoint it resolves to (which may be a link to a file elsewhere).
    pub fn reads_checkpoint(self, arg: &Path) -> Self {
        if !arg.is_dir() {
            return self.reads("the checkpoint", arg);
        }
        let mut guard = self.reads_all(format!("a file of the run {}", arg.display()), arg);
        if let Ok(resolved) = monomrn::train::resolve_checkpoint(arg) {
            guard = guard.reads("the checkpoint", &resolved);
        }
        guard
    }

    /// The command keeps its own files in the folder `dir` (a run or a study) and replaces them itself; an
    /// output the user names must not be one of them.
    pub fn owns_folder(mut self, what: impl Into<String>, dir: &Path) -> Self {
        self.reads.push(Read {
            what: what.into(),
            path: dir.to_path_buf(),
            tree: true,
            own: true,
        });
        self
    }

    /// The command writes the file the flag `flag` names.
    pub fn writes(mut self, flag: impl Into<String>, path: Option<&Path>) -> Self {
        if let Some(path) = path {
            self.writes.push(Write {
                flag: flag.into(),
                path: path.to_path_buf(),
                user: true,
                folder: false,
            });
        }
        self
    }

    /// The command writes the files `names` into the folder `dir` that `flag` names.
    pub fn writes_into<S: AsRef<std::ffi::OsStr>>(
        mut self,
        flag: &str,
        dir: &Path,
        names: impl IntoIterator<Item = S>,
    ) -> Self {
        for name in names {
            self.writes.push(Write {
                flag: format!("{flag} {}", dir.display()),
                path: dir.join(name.as_ref()),
                user: false,
                folder: false,
            });
        }
        self
    }

    /// The command writes files (which, it knows only as it runs) under the folder `dir` that `flag` names: no
    /// input may lie inside it.
    pub fn writes_folder(mut self, flag: &str, dir: &Path) -> Self {
        self.writes.push(Write {
            flag: flag.to_string(),
            path: dir.to_path_buf(),
            user: true,
            folder: true,
        });
        self
    }

    /// Refuses an output that is an input, another output, or a folder of outputs that holds an input.
    ///
    /// # Errors
    /// One line naming the flag, the path and the input or output it is.
    pub fn check(&self) -> anyhow::Result<()> {
        let writes: Vec<(&Write, Identity)> = self
            .writes
            .iter()
            .filter(|w| !is_stream(&w.path))
            .map(|w| (w, Identity::of(&w.path)))
            .collect();
        // A command's own folder, or a folder of outputs, inside a tree of inputs (a run kept inside the dataset
        // folder) is the command's, not the tree's: it is not walked as part of it.
        let set_apart: Vec<PathBuf> = self
            .reads
            .iter()
            .filter(|r| r.own)
            .map(|r| &r.path)
            .chain(self.writes.iter().filter(|w| w.folder).map(|w| &w.path))
            .filter_map(|p| p.canonicalize().ok())
            .collect();
        for read in &self.reads {
            let mut files = Vec::new();
            if read.tree {
                let root = read.path.canonicalize().ok();
                let inner: Vec<&PathBuf> = set_apart
                    .iter()
                    .filter(|p| root.as_ref().is_some_and(|r| p.starts_with(r) && *p != r))
                    .collect();
                walk(&read.path, 0, &inner, &mut files);
            } else {
                files.push(read.path.clone());
            }
            // A tree's files exist, so their inode says all unless a folder of outputs needs their paths.
            let by_inode = read.tree && !writes.iter().any(|(w, _)| w.folder);
            for file in &files {
                let id = if by_inode {
                    Identity::existing(file)
                } else {
                    Identity::of(file)
                };
                for (w, wid) in &writes {
                    if w.folder {
                        if inside(&id, wid) && !read.own {
                            bail!(
                                "{} {} holds {} ({}); choose another folder",
                                w.flag,
                                w.path.display(),
                                read.what,
                                file.display()
                            );
                        }
                    } else if (w.user || !read.own) && wid.same(&id) {
                        let named = if file == &w.path {
                            read.what.clone()
                        } else {
                            format!("{} ({})", read.what, file.display())
                        };
                        bail!(
                            "{} {} is {named}; writing it would destroy it (choose another file)",
                            w.flag,
                            w.path.display()
                        );
                    }
                }
            }
        }
        for (i, (w, id)) in writes.iter().enumerate() {
            if w.folder {
                continue;
            }
            if let Some((other, _)) = writes[..i]
                .iter()
                .find(|(o, oid)| !o.folder && (w.user || o.user) && oid.same(id))
            {
                bail!(
                    "{} {} is also written by {} ({}); choose another file",
                    w.flag,
                    w.path.display(),
                    other.flag,
                    other.path.display()
                );
            }
        }
        Ok(())
    }
}

/// Whether the file `file` lies inside the folder `dir`.
fn inside(file: &Identity, dir: &Identity) -> bool {
    match (&file.path, &dir.path) {
        (Some(f), Some(d)) => f.starts_with(d),
        _ => false,
    }
}

/// Whether `path` is a FIFO or a device (written as a stream, never replaced).
fn is_stream(path: &Path) -> bool {
    std::fs::metadata(path).is_ok_and(|m| ssc_core::atomic::is_stream(&m))
}

/// Every file under `dir` (links followed, at most [`MAX_DEPTH`] folders deep, the folders `skipped` left
/// out), folders themselves not listed.
fn walk(dir: &Path, depth: usize, skipped: &[&PathBuf], files: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        match std::fs::metadata(&path) {
            Ok(m) if m.is_dir() => {
                let apart = !skipped.is_empty()
                    && path
                        .canonicalize()
                        .is_ok_and(|c| skipped.iter().any(|s| **s == c));
                if depth < MAX_DEPTH && !apart {
                    walk(&path, depth + 1, skipped, files);
                }
            }
            Ok(_) => files.push(path),
            Err(_) => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_that_are_inputs_are_refused_by_path_link_and_inode() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        std::fs::create_dir_all(data.join("NYUtest")).unwrap();
        let scene = data.join("NYUtest/NYU0001_0000.bin");
        std::fs::write(&scene, "scene").unwrap();
        let hard = dir.path().join("hard.bin");
        std::fs::hard_link(&scene, &hard).unwrap();
        let check = |out: &Path| {
            Guard::new()
                .reads_dataset(&data)
                .writes("--json", Some(out))
                .check()
        };
        let e = check(&scene).unwrap_err().to_string();
        assert!(
            e.starts_with("--json") && e.contains("a file of the dataset"),
            "{e}"
        );
        assert!(check(&hard).is_err(), "hard link");
        assert!(check(&data.join("NYUtest/../NYUtest/NYU0001_0000.bin")).is_err());
        #[cfg(unix)]
        {
            let link = dir.path().join("link.json");
            std::os::unix::fs::symlink(&scene, &link).unwrap();
            assert!(check(&link).is_err(), "symbolic link");
        }
        check(&dir.path().join("scores.json")).unwrap();
        check(Path::new("/dev/null")).unwrap();
        // Two outputs on one file, and an output folder holding an input.
        let e = Guard::new()
            .writes("--json", Some(&dir.path().join("a")))
            .writes("--plot", Some(&dir.path().join("./a")))
            .check()
            .unwrap_err();
        assert!(e.to_string().contains("also written by --json"), "{e}");
        let e = Guard::new()
            .reads_dataset(&data)
            .writes_folder("--out", dir.path())
            .check()
            .unwrap_err();
        assert!(e.to_string().contains("holds a file of the dataset"), "{e}");
    }

    #[test]
    fn a_commands_own_folder_is_compared_with_user_outputs_only() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("ablation.md"), "old").unwrap();
        std::fs::write(dir.path().join("latest.ckpt"), "ckpt").unwrap();
        let guard = || {
            Guard::new()
                .owns_folder("a file of the study", dir.path())
                .writes_into("--out", dir.path(), ["ablation.md"])
        };
        guard().check().unwrap();
        let ckpt = dir.path().join("latest.ckpt");
        assert!(guard().writes("--json", Some(&ckpt)).check().is_err());
    }

    #[test]
    fn a_run_or_output_folder_inside_the_dataset_is_the_commands_own() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        let run = data.join("runs/a");
        let preds = data.join("preds");
        std::fs::create_dir_all(&run).unwrap();
        std::fs::create_dir_all(&preds).unwrap();
        std::fs::write(data.join("scene.bin"), "scene").unwrap();
        std::fs::write(run.join("latest.ckpt"), "ckpt").unwrap();
        std::fs::write(preds.join("a.npy"), "pred").unwrap();
        Guard::new()
            .reads_dataset(&data)
            .owns_folder("a file of the run", &run)
            .writes_into("--out", &run, ["latest.ckpt"])
            .check()
            .unwrap();
        let predict = |out: &Path| {
            Guard::new()
                .reads_dataset(&data)
                .writes_folder("--out", out)
                .check()
        };
        predict(&preds).unwrap();
        assert!(predict(&data).is_err());
        assert!(predict(dir.path()).is_err());
    }
}
