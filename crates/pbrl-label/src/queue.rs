//! The sequence of pairs one annotator is shown.
//!
//! Every candidate in file order; after each, with probability `gold_rate`, a gold item:
//! the next pair of a shuffled gold set when one is given, otherwise a repeat of one of the
//! annotator's last 50 candidates with its sides swapped. The sequence is a pure function of
//! (number of candidates, number of gold pairs, gold rate, seed, annotator name), so a
//! restarted server rebuilds it and resumes at the number of standing answers. Gold items
//! look like any other item on the page.
use crate::journal::ItemKind;
use pbrl_pairs::rng::Rng;

/// How far back a repeat may reach, in candidates.
pub const REPEAT_WINDOW: u64 = 50;

/// One item of the queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Item {
    /// What it is.
    pub kind: ItemKind,
    /// Row in the candidates (candidate, repeat) or in the gold set (gold).
    pub row: usize,
    /// Segment 1 shown on the left.
    pub swapped: bool,
}

/// FNV-1a of a name: the annotator's share of the seed.
pub fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// The queue of `annotator` over `candidates` pairs, with `gold` pairs (0: repeats).
pub fn build(candidates: usize, gold: usize, gold_rate: f64, seed: u64, annotator: &str) -> Vec<Item> {
    let mut rng = Rng::new(seed ^ name_hash(annotator));
    let mut gold_order: Vec<usize> = (0..gold).collect();
    for i in (1..gold_order.len()).rev() {
        gold_order.swap(i, rng.below(i as u64 + 1) as usize);
    }
    let mut out = Vec::with_capacity(candidates + (candidates as f64 * gold_rate * 1.2) as usize + 1);
    let mut next_gold = 0usize;
    for i in 0..candidates {
        out.push(Item { kind: ItemKind::Candidate, row: i, swapped: false });
        if rng.unit() >= gold_rate {
            continue;
        }
        if gold > 0 {
            let row = gold_order[next_gold % gold];
            next_gold += 1;
            out.push(Item { kind: ItemKind::Gold, row, swapped: rng.unit() < 0.5 });
        } else if i >= 1 {
            let back = 1 + rng.below((i as u64).min(REPEAT_WINDOW));
            out.push(Item { kind: ItemKind::Repeat, row: i - back as usize, swapped: true });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_candidate_once_in_order_and_gold_near_the_rate() {
        let q = build(2000, 0, 0.1, 3, "ana");
        let cands: Vec<usize> = q.iter().filter(|i| i.kind == ItemKind::Candidate).map(|i| i.row).collect();
        assert_eq!(cands, (0..2000).collect::<Vec<_>>());
        let repeats: Vec<&Item> = q.iter().filter(|i| i.kind == ItemKind::Repeat).collect();
        // 1999 Bernoulli(0.1) draws: mean 200, sd 13.4
        assert!((150..250).contains(&repeats.len()), "{}", repeats.len());
        // a repeat is of a candidate already shown, at most 50 back, sides swapped
        let mut shown = 0usize;
        for it in &q {
            match it.kind {
                ItemKind::Candidate => shown = it.row + 1,
                _ => {
                    assert!(it.row < shown && shown - it.row <= REPEAT_WINDOW as usize + 1 && it.swapped);
                }
            }
        }
    }

    #[test]
    fn deterministic_per_annotator_and_gold_cycles_the_set() {
        assert_eq!(build(300, 7, 0.2, 1, "ana"), build(300, 7, 0.2, 1, "ana"));
        assert_ne!(build(300, 7, 0.2, 1, "ana"), build(300, 7, 0.2, 1, "bo"));
        let q = build(300, 7, 0.5, 1, "ana");
        let gold: Vec<usize> = q.iter().filter(|i| i.kind == ItemKind::Gold).map(|i| i.row).collect();
        let mut first: Vec<usize> = gold[..7].to_vec();
        first.sort();
        assert_eq!(first, (0..7).collect::<Vec<_>>(), "each gold pair once before any twice");
        assert_eq!(gold[7..14], gold[..7]);
        assert!(build(50, 0, 0.0, 1, "ana").iter().all(|i| i.kind == ItemKind::Candidate));
    }
}
