//! Per-iteration scalar logs: a CSV table and TensorBoard event files.
//!
//! Both are append-only logs, flushed after every iteration, so a crash loses at most the
//! iteration in flight (the temp-and-rename rule is for files that are replaced, like
//! checkpoints).

pub mod csv;
pub mod tfevents;

pub use csv::CsvLogger;
pub use tfevents::EventWriter;

/// The mean of the values added during one update (an auxiliary term's loss over its
/// mini-batches), taken and reset once per update by the term's `end_update`.
#[derive(Debug, Default, Clone, Copy)]
pub struct RunningMean {
    sum: f64,
    count: usize,
}

impl RunningMean {
    pub fn add(&mut self, value: f64) {
        self.sum += value;
        self.count += 1;
    }

    /// The mean since the last take, or `empty` when nothing was added (each term says what
    /// an update without the term logs: 0, or NaN for "not computed"); resets.
    pub fn take_or(&mut self, empty: f64) -> f64 {
        let mean = if self.count == 0 {
            empty
        } else {
            self.sum / self.count as f64
        };
        *self = Self::default();
        mean
    }
}

#[cfg(test)]
mod tests {
    use super::RunningMean;

    #[test]
    fn running_mean_takes_the_mean_since_the_last_take() {
        let mut m = RunningMean::default();
        assert!(m.take_or(f64::NAN).is_nan());
        m.add(1.0);
        m.add(2.0);
        m.add(6.0);
        assert_eq!(m.take_or(0.0), 3.0);
        assert_eq!(m.take_or(0.0), 0.0);
        m.add(-4.0);
        assert_eq!(m.take_or(f64::NAN), -4.0);
    }
}
