//! The time budget of a training invocation (`--max-minutes`, and a step limit for tests of resuming).

use std::time::Instant;

/// When a run must stop early: `--max-minutes` of wall time, keeping in reserve one more step and one
/// validation (so that the stop itself fits), or a number of steps of this invocation.
#[derive(Debug, Clone)]
pub struct TimeBudget {
    started: Instant,
    budget_s: Option<f64>,
    stop_after_steps: Option<u64>,
    step_time_s: Option<f64>,
    val_time_s: Option<f64>,
    steps: u64,
}

impl TimeBudget {
    /// A budget starting now.
    pub fn new(max_minutes: Option<f64>, stop_after_steps: Option<u64>) -> Self {
        Self {
            started: Instant::now(),
            budget_s: max_minutes.map(|m| m * 60.0),
            stop_after_steps,
            step_time_s: None,
            val_time_s: None,
            steps: 0,
        }
    }

    /// Seconds since the start.
    pub fn elapsed_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// Whether another step (and the validation that may follow it) would overrun. Until a validation has
    /// been timed, it is guessed as half a step per validation batch (`val_batches`: samples / batch size).
    /// The wall-time budget allows one step at least: an invocation that stopped before its first step would
    /// end without a checkpoint, and a fresh run would leave nothing to resume.
    pub fn exhausted(&self, val_batches: f64) -> bool {
        let step = self.step_time_s.unwrap_or(0.0);
        let reserve = step + self.val_time_s.unwrap_or(step * val_batches / 2.0);
        let over_time = self.steps > 0
            && self
                .budget_s
                .is_some_and(|b| self.elapsed_s() + reserve > b);
        over_time || self.stop_after_steps.is_some_and(|n| self.steps >= n)
    }

    /// Counts a step that took `dt` seconds (a moving average keeps the reserve current).
    pub fn record_step(&mut self, dt: f64) {
        self.steps += 1;
        self.step_time_s = Some(self.step_time_s.map_or(dt, |s| 0.8 * s + 0.2 * dt));
    }

    /// Remembers how long a validation took.
    pub fn record_validation(&mut self, dt: f64) {
        self.val_time_s = Some(dt);
    }

    /// Steps of this invocation.
    pub fn steps(&self) -> u64 {
        self.steps
    }
}
