//! Loop statistics kept in fixed-size histograms, so that recording a cycle allocates
//! nothing: compute time per cycle and, when the loop is paced by a clock, period jitter.

use serde::{Deserialize, Serialize};

/// Microsecond bins from 0 to 1999 µs; longer values land in the last bin (and in `max`).
const BINS: usize = 2000;

/// A histogram of durations in nanoseconds, with 1 µs resolution.
#[derive(Clone)]
pub struct Histogram {
    bins: Box<[u32; BINS]>,
    count: u64,
    max_ns: u64,
}

impl Default for Histogram {
    fn default() -> Histogram {
        Histogram {
            bins: Box::new([0; BINS]),
            count: 0,
            max_ns: 0,
        }
    }
}

impl Histogram {
    pub fn record(&mut self, ns: u64) {
        let bin = ((ns / 1000) as usize).min(BINS - 1);
        self.bins[bin] = self.bins[bin].saturating_add(1);
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.bins.iter_mut().zip(other.bins.iter()) {
            *a = a.saturating_add(*b);
        }
        self.count += other.count;
        self.max_ns = self.max_ns.max(other.max_ns);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// The upper edge of the bin holding quantile `q` (0..1), microseconds.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((q * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += n as u64;
            if seen >= rank {
                return if i == BINS - 1 {
                    self.max_ns as f64 / 1e3
                } else {
                    (i + 1) as f64
                };
            }
        }
        self.max_ns as f64 / 1e3
    }

    pub fn summary(&self) -> Quantiles {
        Quantiles {
            p50_us: self.quantile_us(0.5),
            p99_us: self.quantile_us(0.99),
            max_us: self.max_ns as f64 / 1e3,
            count: self.count,
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Quantiles {
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    pub count: u64,
}

/// What a motion's loop measured.
#[derive(Clone, Default)]
pub struct LoopStats {
    /// Time spent in the callback per cycle.
    pub compute: Histogram,
    /// |period − 1 ms| when paced by a clock.
    pub jitter: Histogram,
    /// Periods longer than one cycle (lost packets), which the generator extrapolated over.
    pub extrapolated: u64,
    last_call: Option<std::time::Instant>,
}

impl LoopStats {
    /// Runs and times one call of the loop's callback, `periods` control periods after the
    /// previous one (0 for a motion's first): its compute time, and with `paced` (a loop run
    /// by a clock) how far the time since the previous call is from `periods` ms.
    pub fn timed<T>(&mut self, periods: u32, paced: bool, callback: impl FnOnce() -> T) -> T {
        let t0 = std::time::Instant::now();
        if let Some(last) = self.last_call
            && paced
            && periods > 0
        {
            let since = t0.duration_since(last).as_nanos() as i64;
            self.jitter
                .record((since - 1_000_000 * periods as i64).unsigned_abs());
        }
        self.last_call = Some(t0);
        let out = callback();
        self.compute.record(t0.elapsed().as_nanos() as u64);
        if periods > 1 {
            self.extrapolated += 1;
        }
        out
    }

    pub fn summary(&self) -> LoopSummary {
        LoopSummary {
            compute: self.compute.summary(),
            jitter: self.jitter.summary(),
            extrapolated: self.extrapolated,
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopSummary {
    pub compute: Quantiles,
    pub jitter: Quantiles,
    pub extrapolated: u64,
}

impl std::fmt::Display for LoopSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.compute;
        write!(
            f,
            "compute per cycle p50 {:.0} us, p99 {:.0} us, max {:.1} us over {} cycles",
            c.p50_us, c.p99_us, c.max_us, c.count
        )?;
        if self.jitter.count > 0 {
            let j = &self.jitter;
            write!(
                f,
                "; period jitter p50 {:.0} us, p99 {:.0} us, max {:.1} us",
                j.p50_us, j.p99_us, j.max_us
            )?;
        }
        if self.extrapolated > 0 {
            write!(f, "; {} long periods extrapolated", self.extrapolated)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_of_known_samples() {
        let mut h = Histogram::default();
        for us in 1..=100u64 {
            h.record(us * 1000 - 500);
        }
        assert_eq!(h.quantile_us(0.5), 50.0);
        assert_eq!(h.quantile_us(0.99), 99.0);
        assert_eq!(h.summary().max_us, 99.5);
        h.record(5_000_000);
        assert_eq!(h.summary().max_us, 5000.0);
        assert_eq!(h.quantile_us(1.0), 5000.0);
    }
}
