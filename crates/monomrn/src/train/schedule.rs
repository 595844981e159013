//! Polynomial learning-rate decay (MonoMRN Sec. 4.1: an initial learning rate of 0.1 and the polynomial
//! policy; the paper gives no power, 0.9 is the usual one), which Burn 0.22 does not ship (docs/design.md §2).

use burn::lr_scheduler::{LrScheduler, LrSchedulerRecord};
use burn::optim::LearningRate;

/// `lr(k) = base · (1 − k / total)^power` for step `k = 0, 1, …` (the usual "poly" policy of segmentation and
/// SSC code, stepped per iteration); 0 from `k = total` on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolyLr {
    /// Learning rate at step 0.
    pub base_lr: f64,
    /// Exponent of the decay.
    pub power: f64,
    /// Steps of the whole run.
    pub total_steps: u64,
    /// The next step's index.
    pub step: u64,
}

impl PolyLr {
    /// A schedule at step 0.
    pub fn new(base_lr: f64, power: f64, total_steps: u64) -> Self {
        Self {
            base_lr,
            power,
            total_steps,
            step: 0,
        }
    }

    /// The learning rate of step `k`.
    ///
    /// Hand check: base 0.1, power 0.9, 10 steps: `lr(0) = 0.1`, `lr(5) = 0.1 · 0.5^0.9 = 0.05359`, `lr(10) = 0`.
    pub fn lr_at(&self, k: u64) -> f64 {
        if self.total_steps == 0 || k >= self.total_steps {
            return 0.0;
        }
        self.base_lr * (1.0 - k as f64 / self.total_steps as f64).powf(self.power)
    }
}

impl LrScheduler for PolyLr {
    fn step(&mut self) -> LearningRate {
        let lr = self.lr_at(self.step);
        self.step += 1;
        lr
    }

    fn to_record(&self) -> LrSchedulerRecord {
        LrSchedulerRecord::new().with_scalar("step", self.step)
    }

    fn load_record(&mut self, record: LrSchedulerRecord) {
        if let Some(step) = record.scalar::<u64>("step") {
            self.step = step;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_checked_values() {
        let s = PolyLr::new(0.1, 0.9, 10);
        assert_eq!(s.lr_at(0), 0.1);
        assert!((s.lr_at(5) - 0.1 * 0.5f64.powf(0.9)).abs() < 1e-15);
        assert!((s.lr_at(5) - 0.05359).abs() < 1e-5);
        assert_eq!(s.lr_at(10), 0.0);
    }

    #[test]
    fn record_resumes_the_position() {
        let mut a = PolyLr::new(0.1, 0.9, 10);
        for _ in 0..4 {
            a.step();
        }
        let mut b = PolyLr::new(0.1, 0.9, 10);
        b.load_record(a.to_record());
        assert_eq!(a.step(), b.step());
        assert_eq!(b.step, 5);
    }
}
