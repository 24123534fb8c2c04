//! Latency histograms: fixed 10 us bins up to 200 ms, allocation-free after creation, and
//! their CSV form for `daemon --latency-out` (read by `bench/latency_plot.py`).

use std::io::Write;
use std::path::Path;

/// A fixed-bin latency histogram (10 us bins up to 200 ms), allocation-free after creation.
#[derive(Debug, Clone)]
pub struct Histogram {
    bins: Vec<u64>,
    count: u64,
    max_ns: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram { bins: vec![0; 20_000], count: 0, max_ns: 0 }
    }
}

impl Histogram {
    /// Adds one sample.
    pub fn add(&mut self, ns: u64) {
        let i = ((ns / 10_000) as usize).min(self.bins.len() - 1);
        self.bins[i] += 1;
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
    }
    /// Samples.
    pub fn count(&self) -> u64 {
        self.count
    }
    /// The q-quantile in ms: its bin's upper edge, an upper bound; in the last bin, which holds
    /// everything from 200 ms on, the largest sample (a clipped 200 ms would understate it).
    pub fn quantile_ms(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let target = ((self.count as f64) * q).ceil().max(1.0) as u64;
        let mut acc = 0;
        for (i, b) in self.bins.iter().enumerate() {
            acc += b;
            if acc >= target {
                return if i + 1 == self.bins.len() { self.max_ns as f64 / 1e6 } else { (i + 1) as f64 * 0.01 };
            }
        }
        self.max_ns as f64 / 1e6
    }
    /// Largest sample, ms.
    pub fn max_ms(&self) -> f64 {
        self.max_ns as f64 / 1e6
    }
    /// The non-empty bins: (upper edge in ms, samples); the last bin also holds everything
    /// above 200 ms.
    pub fn bins(&self) -> impl Iterator<Item = (f64, u64)> + '_ {
        self.bins.iter().enumerate().filter(|(_, b)| **b > 0).map(|(i, b)| ((i + 1) as f64 * 0.01, *b))
    }
    /// `p50 .. p99 .. p99.9 .. max .. ms`.
    pub fn summary(&self) -> String {
        format!("p50 {:.2} p99 {:.2} p99.9 {:.2} max {:.2} ms", self.quantile_ms(0.5), self.quantile_ms(0.99), self.quantile_ms(0.999), self.max_ms())
    }
}

/// Writes named histograms as CSV (`histogram,upper_ms,count`, one row per non-empty bin),
/// naming the file in errors.
pub fn write_csv(path: &Path, histograms: &[(&str, &Histogram)]) -> anyhow::Result<()> {
    let mut out = String::from("histogram,upper_ms,count\n");
    for (name, h) in histograms {
        for (ms, n) in h.bins() {
            out.push_str(&format!("{name},{ms:.2},{n}\n"));
        }
    }
    let mut f = std::fs::File::create(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    f.write_all(out.as_bytes()).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quantile_past_the_last_bin_is_the_largest_sample_not_the_bin_edge() {
        let mut h = Histogram::default();
        for _ in 0..95 {
            h.add(1_000_000);
        }
        for ms in [450u64, 500, 520, 640, 700] {
            h.add(ms * 1_000_000);
        }
        assert!((h.quantile_ms(0.5) - 1.01).abs() < 1e-9, "the bin's upper edge: {}", h.summary());
        assert_eq!(h.quantile_ms(0.99), 700.0, "{}", h.summary());
        assert_eq!(h.max_ms(), 700.0);
    }

    #[test]
    fn quantiles_bins_and_csv() {
        let mut h = Histogram::default();
        for us in [15u64, 15, 25, 1_000_000] {
            h.add(us * 1000);
        }
        assert_eq!(h.count(), 4);
        assert!((h.quantile_ms(0.5) - 0.02).abs() < 1e-9);
        assert!((h.max_ms() - 1000.0).abs() < 1e-9);
        let bins: Vec<(f64, u64)> = h.bins().collect();
        assert_eq!(bins.len(), 3);
        assert_eq!(bins[0].1, 2);
        assert!((bins[2].0 - 200.0).abs() < 1e-9, "{bins:?}");
        let path = std::env::temp_dir().join(format!("emg_lat_{}.csv", std::process::id()));
        write_csv(&path, &[("to_hand", &h)]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        assert_eq!(text.lines().count(), 4);
        assert!(text.contains("to_hand,0.02,2"), "{text}");
        assert!(write_csv(Path::new("/nonexistent-dir/x.csv"), &[]).unwrap_err().to_string().contains("/nonexistent-dir/x.csv"));
    }
}
