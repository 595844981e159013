//! `metrics.jsonl`, one JSON object per step and per epoch, and the plot drawn from it.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::plot::{ValPoint, write_plot};
use super::run_files::PLOT_FILE;
use super::{TrainError, io_error};

/// Appends JSON lines to `metrics.jsonl` and keeps what the plot needs.
pub(super) struct MetricsLog {
    path: PathBuf,
    losses: Vec<(u64, f64)>,
    val: Vec<ValPoint>,
}

impl MetricsLog {
    /// A fresh log, or (on resume) the existing one cut back to the lines up to `step`, so that the steps
    /// redone after a crash are not logged twice.
    pub(super) fn open(path: PathBuf, resume_step: Option<u64>) -> Result<Self, TrainError> {
        let mut log = Self {
            path,
            losses: Vec::new(),
            val: Vec::new(),
        };
        let mut kept = String::new();
        if let Some(limit) = resume_step
            && let Ok(text) = std::fs::read_to_string(&log.path)
        {
            for line in text.lines() {
                let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
                    continue;
                };
                if v["step"].as_u64().is_none_or(|s| s > limit) {
                    continue;
                }
                log.remember(&v);
                kept.push_str(line);
                kept.push('\n');
            }
        }
        // Replaced, never truncated in place: a kill here leaves the old log whole.
        ssc_core::atomic::write_atomic(&log.path, kept.as_bytes()).map_err(io_error(&log.path))?;
        Ok(log)
    }

    fn remember(&mut self, v: &serde_json::Value) {
        let step = v["step"].as_u64().unwrap_or(0);
        match v["type"].as_str() {
            Some("step") => self
                .losses
                .push((step, v["loss"].as_f64().unwrap_or(f64::NAN))),
            Some("epoch") if v["val"].is_object() => {
                let s = |out: &str, key: &str| {
                    let node = &v["val"][out];
                    match key {
                        "iou" => node["completion"]["iou"].as_f64(),
                        _ => node["ssc"]["miou"].as_f64(),
                    }
                    .unwrap_or(0.0)
                };
                self.val.push((
                    step,
                    s("coarse", "iou"),
                    s("coarse", "miou"),
                    s("final", "iou"),
                    s("final", "miou"),
                ));
            }
            _ => {}
        }
    }

    pub(super) fn append(&mut self, v: serde_json::Value) -> Result<(), TrainError> {
        self.remember(&v);
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(io_error(&self.path))?;
        writeln!(f, "{v}").map_err(io_error(&self.path))
    }

    /// Draws the loss and metric curves logged so far into the run directory's `plot.png`.
    pub(super) fn plot(&self, run_dir: &Path) -> Result<(), TrainError> {
        let path = run_dir.join(PLOT_FILE);
        write_plot(&path, &self.losses, &self.val)
            .map_err(|source| TrainError::Plot { path, source })
    }
}
