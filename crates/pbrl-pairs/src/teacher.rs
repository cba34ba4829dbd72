//! Scripted teachers: labels from ground-truth segment rewards.
//!
//! Labels are `1.0` when segment 1 is preferred, `0.0` when segment 0 is, `0.5` for a tie.
//! The oracle is LiRE / APPO's default; the others are B-Pref's (Lee et al., 2021) scripted
//! irrationalities, each on its own. Random teachers draw their noise from
//! [`crate::rng::pair_uniform`]`(seed, pair_id)`, so a label depends only on its pair.

/// A teacher and its parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "name", rename_all = "lowercase")]
pub enum Teacher {
    /// Undiscounted returns; tie (0.5) when `|R0 − R1| ≤ tie_threshold`.
    Oracle {
        /// Largest return gap that is a tie.
        tie_threshold: f64,
    },
    /// Bradley-Terry: segment 1 preferred with probability `σ(β (R1 − R0))`.
    Stochastic {
        /// Rationality β (B-Pref: 1 is noisy, large is near-oracle).
        beta: f64,
    },
    /// The strict oracle label, flipped with probability ε.
    Mistake {
        /// Flip probability.
        epsilon: f64,
    },
    /// Pairs whose returns are both below `threshold` are skipped (no label).
    Skip {
        /// Return below which a segment is uninformative.
        threshold: f64,
    },
    /// Tie when `|R0 − R1| < threshold`, else the strict oracle label.
    Equal {
        /// Return gap below which the segments look equal.
        threshold: f64,
    },
    /// Returns discounted towards the past: `Σ_t γ^(L−1−t) r_t` (later steps weigh more).
    Myopic {
        /// Discount γ.
        gamma: f64,
    },
}

/// Default B-Pref parameters.
pub const DEFAULT_BETA: f64 = 1.0;
/// Default B-Pref mistake rate.
pub const DEFAULT_EPSILON: f64 = 0.1;
/// Default B-Pref myopic discount.
pub const DEFAULT_GAMMA: f64 = 0.9;

/// Oracle tie threshold for a store's environment: 0.5·L for Meta-World, 0.05·L for
/// DeepMind Control (LiRE's settings, rewards per step in [0, 10] and [0, 1]), 0 otherwise.
pub fn default_tie_threshold(env: Option<&str>, segment_len: u32) -> f64 {
    match env {
        Some(e) if e.starts_with("metaworld:") => 0.5 * segment_len as f64,
        Some(e) if e.starts_with("dmc:") => 0.05 * segment_len as f64,
        _ => 0.0,
    }
}

/// Sum of rewards in step order, in f64.
pub fn segment_return(rewards: &[f32]) -> f64 {
    rewards.iter().map(|&r| r as f64).sum()
}

/// `Σ_t γ^(L−1−t) r_t`.
pub fn myopic_return(rewards: &[f32], gamma: f64) -> f64 {
    let mut w = 1.0;
    let mut total = 0.0;
    for &r in rewards.iter().rev() {
        total += w * r as f64;
        w *= gamma;
    }
    total
}

fn strict(r0: f64, r1: f64) -> f32 {
    if r1 > r0 {
        1.0
    } else if r0 > r1 {
        0.0
    } else {
        0.5
    }
}

impl Teacher {
    /// Short name (`oracle`, `stochastic`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            Teacher::Oracle { .. } => "oracle",
            Teacher::Stochastic { .. } => "stochastic",
            Teacher::Mistake { .. } => "mistake",
            Teacher::Skip { .. } => "skip",
            Teacher::Equal { .. } => "equal",
            Teacher::Myopic { .. } => "myopic",
        }
    }

    /// The label for segments with rewards `s0`, `s1`, or `None` when the teacher skips the
    /// pair. `u` is the pair's uniform draw.
    pub fn label(&self, s0: &[f32], s1: &[f32], u: f64) -> Option<f32> {
        let (r0, r1) = (segment_return(s0), segment_return(s1));
        Some(match *self {
            Teacher::Oracle { tie_threshold } => {
                if (r0 - r1).abs() <= tie_threshold {
                    0.5
                } else {
                    strict(r0, r1)
                }
            }
            Teacher::Stochastic { beta } => {
                let p1 = 1.0 / (1.0 + (-beta * (r1 - r0)).exp());
                if u < p1 { 1.0 } else { 0.0 }
            }
            Teacher::Mistake { epsilon } => {
                let l = strict(r0, r1);
                if u < epsilon { 1.0 - l } else { l }
            }
            Teacher::Skip { threshold } => {
                if r0 < threshold && r1 < threshold {
                    return None;
                }
                strict(r0, r1)
            }
            Teacher::Equal { threshold } => {
                if (r0 - r1).abs() < threshold {
                    0.5
                } else {
                    strict(r0, r1)
                }
            }
            Teacher::Myopic { gamma } => strict(myopic_return(s0, gamma), myopic_return(s1, gamma)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn oracle_tie_is_inclusive_at_the_threshold() {
        let t = Teacher::Oracle { tie_threshold: 2.0 };
        assert_eq!(t.label(&[1.0, 1.0], &[2.0, 2.0], 0.0), Some(0.5)); // |ΔR| = 2 = threshold
        assert_eq!(t.label(&[1.0, 1.0], &[2.0, 2.5], 0.0), Some(1.0));
        assert_eq!(t.label(&[3.0, 2.0], &[1.0, 1.0], 0.0), Some(0.0));
        let e = Teacher::Equal { threshold: 2.0 };
        assert_eq!(e.label(&[1.0, 1.0], &[2.0, 2.0], 0.0), Some(1.0)); // strict below for `equal`
    }

    #[test]
    fn myopic_weighs_later_steps_more() {
        // Same undiscounted return; segment 1 earns late, segment 0 early.
        let t = Teacher::Myopic { gamma: 0.5 };
        assert_eq!(t.label(&[4.0, 0.0], &[0.0, 4.0], 0.0), Some(1.0));
        assert!((myopic_return(&[1.0, 2.0, 3.0], 0.5) - (0.25 + 1.0 + 3.0)).abs() < 1e-12);
    }

    #[test]
    fn stochastic_mistake_and_skip() {
        let s = Teacher::Stochastic { beta: 1.0 };
        // ΔR = 1: p1 = σ(1) ≈ 0.731
        assert_eq!(s.label(&[0.0], &[1.0], 0.73), Some(1.0));
        assert_eq!(s.label(&[0.0], &[1.0], 0.74), Some(0.0));
        let m = Teacher::Mistake { epsilon: 0.1 };
        assert_eq!(m.label(&[0.0], &[1.0], 0.05), Some(0.0));
        assert_eq!(m.label(&[0.0], &[1.0], 0.5), Some(1.0));
        let k = Teacher::Skip { threshold: 1.0 };
        assert_eq!(k.label(&[0.5], &[0.9], 0.0), None);
        assert_eq!(k.label(&[0.5], &[1.0], 0.0), Some(1.0));
    }
}
