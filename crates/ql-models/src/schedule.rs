//! The learning-rate schedule: linear warm-up, then cyclic cosine annealing.

use burn::config::Config;

/// Linear warm-up from 0 to `lr` over `warmup` steps, then cosine cycles of `cycle` steps each
/// from `lr` down to `lr · min_ratio` (every cycle restarts at `lr`).
#[derive(Config, Debug)]
pub struct LrSchedule {
    /// Peak learning rate.
    #[config(default = 1.0e-4)]
    pub lr: f64,
    /// Warm-up steps.
    #[config(default = 100)]
    pub warmup: usize,
    /// Steps per cosine cycle.
    #[config(default = 2000)]
    pub cycle: usize,
    /// The floor of each cycle, as a fraction of `lr`.
    #[config(default = 0.1)]
    pub min_ratio: f64,
}

impl LrSchedule {
    /// The learning rate of step `step` (0-based).
    pub fn at(&self, step: usize) -> f64 {
        if step < self.warmup {
            return self.lr * (step + 1) as f64 / self.warmup as f64;
        }
        let cycle = self.cycle.max(1);
        let x = ((step - self.warmup) % cycle) as f64 / cycle as f64;
        let floor = self.lr * self.min_ratio;
        floor + (self.lr - floor) * (1.0 + (std::f64::consts::PI * x).cos()) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warms_up_then_cycles() {
        let s = LrSchedule::new().with_lr(1.0).with_warmup(10).with_cycle(100).with_min_ratio(0.0);
        assert!((s.at(0) - 0.1).abs() < 1e-12);
        assert!((s.at(9) - 1.0).abs() < 1e-12);
        assert!((s.at(10) - 1.0).abs() < 1e-12);
        assert!((s.at(60) - 0.5).abs() < 1e-12);
        assert!(s.at(109) < 0.01);
        assert!((s.at(110) - 1.0).abs() < 1e-12, "a new cycle restarts at the peak");
    }
}
