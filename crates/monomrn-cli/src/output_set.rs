//! The output set of `infer` and `demo`: the label grid, the model-size input image, `scene.json` and the
//! exports, staged in a hidden folder beside `--out` and moved in as one set.
//!
//! A staging folder is named `.monomrn-out-<pid>-*` (the set aside earlier outputs `.monomrn-old-<pid>-*`),
//! so that a later run can tell the folders of a killed process from those of a live one and remove them.

use std::ffi::OsString;
use std::io;
use std::path::{Path, PathBuf};

use anyhow::Context;
use monomrn::config::{DatasetKind, MonoMrnConfig};
use monomrn::infer::{Prediction, PreparedInput, SceneDescription};
use ssc_export::{ExportCamera, SceneExport, write_scene};

/// Name of the label grid written by `infer` and `demo`.
pub const PREDICTION_NPY: &str = "prediction.npy";
/// Name of the predicted depth map (models that predict their depth): f32 metres, `[height, width]` of the
/// model's input, the camera `scene.json` names `model_camera`.
pub const DEPTH_NPY: &str = "depth.npy";
/// Name of the SemanticKITTI submission file (KITTI models only).
pub const PREDICTION_LABEL: &str = "prediction.label";
/// Name of the model-size input image.
pub const INPUT_PNG: &str = "input.png";
/// Name of the grid's placement and cameras ([`SceneDescription`]).
pub const SCENE_JSON: &str = "scene.json";

/// Prefix of a staging folder.
const STAGE_PREFIX: &str = ".monomrn-out-";
/// Prefix of the folder the replaced outputs are set aside in.
const OLD_PREFIX: &str = ".monomrn-old-";

/// Every file name an output set may hold: what [`write_outputs`] writes and what an earlier run of it may
/// have left (a KITTI model's `prediction.label`).
pub fn output_names() -> impl Iterator<Item = &'static str> {
    [
        PREDICTION_NPY,
        DEPTH_NPY,
        PREDICTION_LABEL,
        INPUT_PNG,
        SCENE_JSON,
    ]
    .into_iter()
    .chain(ssc_export::SCENE_FILES)
}

/// Writes every output into `dir`. Everything is written into a hidden staging folder beside `dir` first, then
/// moved in (one rename per file, or of the whole folder when `dir` does not exist yet), so a failure leaves no
/// partial output. Staging folders of killed runs beside `dir` are removed first. Returns the final paths.
///
/// # Errors
/// `dir` is a file, or an error of writing or moving the files, naming the file.
pub fn write_outputs(
    dir: &Path,
    config: &MonoMrnConfig,
    input: &PreparedInput,
    scene: &SceneDescription,
    prediction: &Prediction,
    ground_truth: Option<&[u8]>,
    title: &str,
) -> anyhow::Result<Vec<PathBuf>> {
    if dir.exists() && !dir.is_dir() {
        anyhow::bail!("--out {} exists and is not a folder", dir.display());
    }
    let staging = stage_beside(dir)?;
    let stage = staging.path();
    let grid = input.placement.eval_grid;

    let [w, h] = input.fit.model_size;
    ssc_core::npy::write_npy(
        &stage.join(PREDICTION_NPY),
        &grid.dims,
        &prediction.final_labels,
    )?;
    if let Some(depth) = &prediction.predicted_depth_m {
        ssc_core::npy::write_npy(&stage.join(DEPTH_NPY), &[h, w], depth)?;
    }
    if config.dataset.kind == DatasetKind::Kitti && grid.dims == ssc_core::grid::KITTI_DIMS {
        ssc_core::kitti::write_prediction_label(
            &stage.join(PREDICTION_LABEL),
            &prediction.final_labels,
        )?;
    }
    let scene_path = stage.join(SCENE_JSON);
    scene
        .write(&scene_path)
        .with_context(|| format!("writing {}", scene_path.display()))?;
    let png_path = stage.join(INPUT_PNG);
    input
        .image_rgb
        .save(&png_path)
        .with_context(|| format!("writing {}", png_path.display()))?;

    let labels = config.dataset.kind.label_set();
    let scene = SceneExport {
        title,
        grid,
        class_names: &labels.class_names,
        palette_rgb: &labels.palette_rgb,
        prediction: &prediction.final_labels,
        coarse: Some(&prediction.coarse_labels),
        ground_truth,
        camera: Some(ExportCamera {
            intrinsics: input.fit.intrinsics,
            cam_from_world: input.placement.cam_from_world,
            image_size: ssc_core::camera::ImageSize {
                width: w,
                height: h,
            },
        }),
        image: Some(&input.image_rgb),
    };
    write_scene(stage, &scene)?;

    let names: Vec<OsString> = std::fs::read_dir(stage)
        .with_context(|| format!("listing {}", stage.display()))?
        .map(|e| e.map(|e| e.file_name()))
        .collect::<Result<_, _>>()
        .with_context(|| format!("listing {}", stage.display()))?;
    if !dir.exists() {
        replace_folder(staging, dir)?;
    } else {
        let owned: Vec<&str> = output_names().collect();
        replace_file_set(stage, dir, &names, &owned)?;
    }
    let mut files: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
    files.sort();
    Ok(files)
}

/// A new staging folder beside `dir` (in its parent, created if missing), after the staging folders of
/// killed runs there are removed.
///
/// # Errors
/// The parent cannot be created, or the staging folder in it.
pub fn stage_beside(dir: &Path) -> anyhow::Result<tempfile::TempDir> {
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).with_context(|| format!("creating {}", parent.display()))?;
    remove_stale_stages(&parent);
    tempfile::Builder::new()
        .prefix(&own_prefix(STAGE_PREFIX))
        .tempdir_in(&parent)
        .with_context(|| format!("creating a staging folder in {}", parent.display()))
}

/// Puts the staged folder in place of `dir` whole: a missing or empty `dir` is replaced by a rename; an
/// existing one is set aside first, and deleted once the new one is in place (or put back when the move
/// fails).
///
/// # Errors
/// The failed rename, after the rollback.
pub fn replace_folder(stage: tempfile::TempDir, dir: &Path) -> anyhow::Result<()> {
    // An empty folder is removed so that the rename can take its name (a folder holding files stays).
    let _ = std::fs::remove_dir(dir);
    let moving = || format!("moving {} into place", dir.display());
    if dir.exists() {
        let parent = stage
            .path()
            .parent()
            .unwrap_or(Path::new("."))
            .to_path_buf();
        let old = tempfile::Builder::new()
            .prefix(&own_prefix(OLD_PREFIX))
            .tempdir_in(&parent)
            .with_context(|| {
                format!(
                    "creating a folder for the replaced files in {}",
                    parent.display()
                )
            })?;
        let aside = old.path().join("set-aside");
        std::fs::rename(dir, &aside).with_context(|| format!("setting {} aside", dir.display()))?;
        if let Err(e) = std::fs::rename(stage.path(), dir) {
            let _ = std::fs::rename(&aside, dir);
            return Err(e).with_context(moving);
        }
        let _ = stage.keep();
        set_dir_mode(dir);
        drop(old);
        return Ok(());
    }
    let kept = stage.keep();
    if let Err(e) = std::fs::rename(&kept, dir) {
        let _ = std::fs::remove_dir_all(&kept);
        return Err(e).with_context(moving);
    }
    set_dir_mode(dir);
    Ok(())
}

/// tempfile creates folders 0700; an output folder is an ordinary one (0755).
fn set_dir_mode(dir: &Path) {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o755));
    }
}

/// `prefix` with this process's id, which tells a later run whether the folder's owner is alive.
fn own_prefix(prefix: &str) -> String {
    format!("{prefix}{}-", std::process::id())
}

/// Removes the staging and set-aside folders in `parent` whose process is gone (killed before it moved its
/// set in or deleted the old one). A folder of a live process, or one whose name holds no process id, is
/// left alone; a failed removal is ignored (it is tried again by the next run).
fn remove_stale_stages(parent: &Path) {
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(name) = name.to_str() else {
            continue;
        };
        let owner = [STAGE_PREFIX, OLD_PREFIX]
            .iter()
            .find_map(|p| name.strip_prefix(p))
            .and_then(|rest| rest.split('-').next())
            .and_then(|pid| pid.parse::<u32>().ok());
        if owner.is_some_and(|pid| !process_alive(pid)) && entry.path().is_dir() {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

/// Whether a process `pid` exists (signal 0 checks without sending). Off Unix, every process is taken as
/// alive, so nothing is removed.
fn process_alive(pid: u32) -> bool {
    #[cfg(unix)]
    {
        let Ok(pid) = libc::pid_t::try_from(pid) else {
            return true;
        };
        // SAFETY: kill with signal 0 only checks that the process exists and may be signalled.
        let r = unsafe { libc::kill(pid, 0) };
        r == 0 || io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
    }
    #[cfg(not(unix))]
    {
        let _ = pid;
        true
    }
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
        .prefix(&own_prefix(OLD_PREFIX))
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
