/// Running per-dimension mean and standard deviation of observations.
///
/// Sums are kept in f64 around a shift (the first observation), which keeps the
/// `E[x²] − E[x]²` form accurate for data far from zero, and is a single pass of adds.
#[derive(Debug, Clone)]
pub struct ObsStats {
    shift: Vec<f64>,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
    count: u64,
}

impl ObsStats {
    /// Empty statistics for `dim`-wide observations.
    pub fn new(dim: usize) -> Self {
        ObsStats { shift: Vec::new(), sum: vec![0.0; dim], sum_sq: vec![0.0; dim], count: 0 }
    }

    /// Adds rows of a flat row-major `dim`-wide matrix.
    pub fn add_rows(&mut self, rows: &[f32]) {
        let dim = self.sum.len();
        if dim == 0 || rows.is_empty() {
            self.count += if dim == 0 { 0 } else { (rows.len() / dim) as u64 };
            return;
        }
        if self.shift.is_empty() {
            self.shift = rows[..dim].iter().map(|&v| v as f64).collect();
        }
        for row in rows.chunks_exact(dim) {
            for j in 0..dim {
                let d = row[j] as f64 - self.shift[j];
                self.sum[j] += d;
                self.sum_sq[j] += d * d;
            }
        }
        self.count += (rows.len() / dim) as u64;
    }

    /// Per-dimension mean and population standard deviation (zeros when empty).
    pub fn mean_std(&self) -> (Vec<f64>, Vec<f64>) {
        let dim = self.sum.len();
        if self.count == 0 {
            return (vec![0.0; dim], vec![0.0; dim]);
        }
        let n = self.count as f64;
        let mean = (0..dim).map(|j| self.shift[j] + self.sum[j] / n).collect();
        let std = (0..dim)
            .map(|j| {
                let m = self.sum[j] / n;
                (self.sum_sq[j] / n - m * m).max(0.0).sqrt()
            })
            .collect();
        (mean, std)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn matches_two_pass_statistics() {
        let rows: Vec<f32> = (0..300).map(|i| 1000.0 + (i as f32 * 0.37).sin() * (1 + i % 3) as f32).collect();
        let mut s = ObsStats::new(3);
        s.add_rows(&rows[..90]);
        s.add_rows(&rows[90..]);
        let (mean, std) = s.mean_std();
        for j in 0..3 {
            let col: Vec<f64> = rows.chunks(3).map(|r| r[j] as f64).collect();
            let m = col.iter().sum::<f64>() / col.len() as f64;
            let v = col.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / col.len() as f64;
            assert!((mean[j] - m).abs() < 1e-9, "{} vs {}", mean[j], m);
            assert!((std[j] - v.sqrt()).abs() < 1e-7, "{} vs {}", std[j], v.sqrt());
        }
    }
}
