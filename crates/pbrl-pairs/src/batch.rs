//! Batches of unlabelled segment pairs from episodes held in memory — the trainer's
//! resident buffer. The same [`SegmentSampler`] decides which segments, so the trainer's
//! pairs follow the same law as the labelled ones.
use crate::rng::Rng;
use crate::segments::SegmentSampler;
use pbrl_store::Episode;

/// `pairs × 2 × L` steps, row-major, reused between fills.
#[derive(Debug, Clone, Default)]
pub struct PairBatch {
    /// Pairs in the batch.
    pub pairs: usize,
    /// Steps per segment.
    pub segment_len: usize,
    /// `[pairs, 2, L, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[pairs, 2, L, action_dim]`.
    pub action: Vec<f32>,
    /// `[pairs, 2, L, obs_dim]`, s_{l+1} of each step.
    pub next_obs: Vec<f32>,
    /// `[pairs, 2, L]`: the step ended in a true terminal (V(s_{l+1}) = 0 there).
    pub terminated: Vec<bool>,
    /// `[pairs, 2, L]` ground-truth rewards (diagnostics only; the learner uses r̂).
    pub reward: Vec<f32>,
    /// `[pairs, 2]` (episode position, start).
    pub segments: Vec<(usize, u32)>,
}

impl PairBatch {
    /// Draws `pairs` pairs (two independent uniform segments each) from `episodes`, which
    /// must be the list `sampler` was built over.
    pub fn fill(&mut self, episodes: &[Episode], sampler: &SegmentSampler, rng: &mut Rng, pairs: usize) {
        let l = sampler.segment_len() as usize;
        self.pairs = pairs;
        self.segment_len = l;
        self.obs.clear();
        self.action.clear();
        self.next_obs.clear();
        self.terminated.clear();
        self.reward.clear();
        self.segments.clear();
        for _ in 0..2 * pairs {
            let seg = sampler.sample(rng);
            let ep = &episodes[seg.episode];
            let (od, ad) = (ep.obs_dim, ep.action_dim);
            let (s, e) = (seg.start as usize, seg.start as usize + l);
            self.obs.extend_from_slice(&ep.obs[s * od..e * od]);
            self.action.extend_from_slice(&ep.action[s * ad..e * ad]);
            self.next_obs.extend_from_slice(&ep.next_obs[s * od..e * od]);
            self.terminated.extend_from_slice(&ep.terminated[s..e]);
            self.reward.extend_from_slice(&ep.reward[s..e]);
            self.segments.push((seg.episode, seg.start));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segments::StartMode;

    #[test]
    fn batches_hold_the_sampled_segments() {
        let mut eps = Vec::new();
        for (i, len) in [30usize, 26, 40].into_iter().enumerate() {
            let mut ep = Episode::new(i as u64, "t", 2, 1);
            for t in 0..len {
                let v = (i * 1000 + t) as f32;
                ep.push_step(&[v, -v], &[v], v, &[v + 1.0, -v - 1.0], false, t + 1 == len, None);
            }
            eps.push(ep);
        }
        let sampler = SegmentSampler::new(eps.iter().map(|e| e.len() as u32), 25, StartMode::Uniform);
        let mut b = PairBatch::default();
        b.fill(&eps, &sampler, &mut Rng::new(3), 16);
        assert_eq!(b.obs.len(), 16 * 2 * 25 * 2);
        for (k, &(e, s)) in b.segments.iter().enumerate() {
            for l in 0..25 {
                let v = (e * 1000 + s as usize + l) as f32;
                assert_eq!(b.obs[(k * 25 + l) * 2], v);
                assert_eq!(b.next_obs[(k * 25 + l) * 2], v + 1.0);
                assert_eq!(b.reward[k * 25 + l], v);
            }
        }
    }
}
