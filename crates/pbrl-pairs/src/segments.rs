//! Segments: `L` consecutive steps inside one episode, drawn so that every valid segment is
//! equally likely.
//!
//! An episode of `n ≥ L` steps holds `n − L + 1` segments (starts `0..=n−L`); shorter
//! episodes hold none and are skipped (and counted). A draw takes one integer `u` uniformly
//! in `[0, S)`, `S` = the number of segments in the whole set, and maps it to (episode,
//! start) through the cumulative counts — episode `e` with probability `(n_e − L + 1)/S`,
//! then its start uniformly. Memory is one `u64` per episode.
//!
//! [`StartMode::Lire`] reproduces LiRE / APPO's `randint(0, n − L)`, which never starts a
//! segment at `n − L` (so the last step of an episode is never used): `n − L` starts per
//! episode.
use crate::rng::Rng;

/// Which starts are valid in an episode of `n` steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StartMode {
    /// `0..=n−L`: every segment inside the episode.
    #[default]
    Uniform,
    /// `0..n−L`, as LiRE's `randint(0, 500 − L)`.
    Lire,
}

impl StartMode {
    /// Number of valid starts in an episode of `len` steps.
    pub fn starts(self, len: u32, segment_len: u32) -> u64 {
        if len < segment_len {
            return 0;
        }
        let n = (len - segment_len) as u64;
        match self {
            StartMode::Uniform => n + 1,
            StartMode::Lire => n,
        }
    }
}

/// One segment: the episode's position in the sampler's list and the first step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Segment {
    /// Position of the episode in the list the sampler was built from.
    pub episode: usize,
    /// First step.
    pub start: u32,
}

/// Draws segments uniformly over a list of episode lengths.
#[derive(Debug, Clone)]
pub struct SegmentSampler {
    /// `cum[i]` = number of segments in episodes `0..=i`.
    cum: Vec<u64>,
    segment_len: u32,
    mode: StartMode,
    skipped: usize,
}

impl SegmentSampler {
    /// A sampler over episodes of the given lengths.
    pub fn new(lengths: impl IntoIterator<Item = u32>, segment_len: u32, mode: StartMode) -> Self {
        let mut total = 0u64;
        let mut skipped = 0;
        let cum = lengths
            .into_iter()
            .map(|len| {
                let k = mode.starts(len, segment_len);
                if k == 0 {
                    skipped += 1;
                }
                total += k;
                total
            })
            .collect();
        SegmentSampler { cum, segment_len, mode, skipped }
    }

    /// Total number of valid segments.
    pub fn segments(&self) -> u64 {
        self.cum.last().copied().unwrap_or(0)
    }

    /// Episodes too short to hold a segment.
    pub fn skipped_episodes(&self) -> usize {
        self.skipped
    }

    /// Segment length.
    pub fn segment_len(&self) -> u32 {
        self.segment_len
    }

    /// Start mode.
    pub fn mode(&self) -> StartMode {
        self.mode
    }

    /// The `u`-th segment in (episode, start) order, `u < segments()`.
    pub fn nth(&self, u: u64) -> Segment {
        let episode = self.cum.partition_point(|&c| c <= u);
        let before = if episode == 0 { 0 } else { self.cum[episode - 1] };
        Segment { episode, start: (u - before) as u32 }
    }

    /// One uniformly drawn segment. Panics if there are none (check [`Self::segments`]).
    pub fn sample(&self, rng: &mut Rng) -> Segment {
        self.nth(rng.below(self.segments()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Upper critical value of χ²(k) at significance `alpha` ≈ 1e-3 (z = 3.090), by the
    /// Wilson–Hilferty approximation, accurate to well under 1 % for k ≥ 30.
    fn chi2_critical(k: f64) -> f64 {
        let z = 3.090;
        k * (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3)
    }

    fn chi2(counts: &[u64], expected: f64) -> f64 {
        counts.iter().map(|&c| (c as f64 - expected).powi(2) / expected).sum()
    }

    #[test]
    fn every_valid_segment_is_equally_likely() {
        // Episodes of different lengths, some shorter than L (skipped).
        let lengths = [40u32, 25, 60, 10, 33, 60, 24];
        let l = 25;
        for mode in [StartMode::Uniform, StartMode::Lire] {
            let s = SegmentSampler::new(lengths, l, mode);
            let expected_segments: u64 = lengths.iter().map(|&n| mode.starts(n, l)).sum();
            assert_eq!(s.segments(), expected_segments);
            assert_eq!(s.skipped_episodes(), if mode == StartMode::Uniform { 2 } else { 3 });
            let cells: Vec<Segment> = (0..s.segments()).map(|u| s.nth(u)).collect();
            for c in &cells {
                let n = lengths[c.episode];
                assert!(c.start + l <= n, "{c:?} crosses the end of an episode of {n}");
                if mode == StartMode::Lire {
                    assert!(c.start + l < n, "LiRE mode never starts at n - L");
                }
            }
            let mut rng = Rng::new(2024);
            let draws = 400 * cells.len() as u64;
            let mut counts = std::collections::HashMap::new();
            for _ in 0..draws {
                *counts.entry(s.sample(&mut rng)).or_insert(0u64) += 1;
            }
            assert_eq!(counts.len(), cells.len(), "some valid segment never drawn");
            let observed: Vec<u64> = cells.iter().map(|c| counts[c]).collect();
            // Cells are equiprobable: χ² against the uniform law, df = cells − 1, at
            // α = 0.001 (a fixed seed makes this deterministic; the threshold says a
            // correct sampler would fail it once in a thousand seeds).
            let stat = chi2(&observed, draws as f64 / cells.len() as f64);
            let crit = chi2_critical(cells.len() as f64 - 1.0);
            assert!(stat < crit, "{mode:?}: chi2 {stat:.1} >= {crit:.1}");
            // Episode frequencies follow (n − L + 1)/S.
            let mut per_episode = vec![0u64; lengths.len()];
            for (c, n) in cells.iter().zip(&observed) {
                per_episode[c.episode] += n;
            }
            for (e, &n) in lengths.iter().enumerate() {
                let p = mode.starts(n, l) as f64 / s.segments() as f64;
                let sd = (draws as f64 * p * (1.0 - p)).sqrt();
                assert!((per_episode[e] as f64 - draws as f64 * p).abs() <= 4.0 * sd + 1e-9, "episode {e}");
            }
        }
    }
}
