//! How consistent the labels of a journal are: per annotator, agreement with gold pairs, with
//! their own repeats and with the candidates' scripted teacher (where the candidates were
//! sampled with one); between annotators, Cohen's κ on the candidates both answered; time
//! per label.
//!
//! Labels are compared as three categories (segment 0, segment 1, equal); skips take part in
//! nothing but their count.
use crate::journal::{answers_of, annotators, Answer, ItemKind, Record};
use serde::Serialize;
use std::collections::HashMap;

/// Matches among compared labels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Agreement {
    /// Pairs compared.
    pub compared: u64,
    /// Of them, the same label.
    pub agreed: u64,
    /// agreed / compared, `None` when nothing was compared.
    pub rate: Option<f64>,
}

impl Agreement {
    fn add(&mut self, a: f32, b: f32) {
        self.compared += 1;
        self.agreed += u64::from(category(a) == category(b));
        self.rate = Some(self.agreed as f64 / self.compared as f64);
    }
}

/// 0 (segment 0), 1 (equal), 2 (segment 1).
fn category(label: f32) -> usize {
    if label < 0.25 {
        0
    } else if label > 0.75 {
        2
    } else {
        1
    }
}

/// One annotator's numbers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnnotatorReport {
    /// Name.
    pub annotator: String,
    /// Standing answers, every kind.
    pub answers: u64,
    /// Candidates labelled (not skipped).
    pub labelled: u64,
    /// Candidates skipped.
    pub skipped: u64,
    /// Candidates answered "equal".
    pub equal: u64,
    /// Undo records.
    pub undos: u64,
    /// Median milliseconds per answer.
    pub median_ms: Option<u64>,
    /// 90th percentile of milliseconds per answer.
    pub p90_ms: Option<u64>,
    /// Gold pairs answered against their known label.
    pub gold: Agreement,
    /// Repeats against the same annotator's first answer to the pair.
    pub repeats: Agreement,
    /// Candidates against the label the candidates' teacher gave them (where it gave one).
    pub teacher: Agreement,
}

/// Cohen's κ of two annotators.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairKappa {
    /// First annotator.
    pub a: String,
    /// Second annotator.
    pub b: String,
    /// Candidates both labelled.
    pub common: u64,
    /// Raw agreement among them.
    pub agreement: Option<f64>,
    /// κ = (p_o − p_e) / (1 − p_e), `None` when undefined (nothing in common, or p_e = 1).
    pub kappa: Option<f64>,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// Per annotator, in order of their first record.
    pub annotators: Vec<AnnotatorReport>,
    /// Each pair of annotators.
    pub kappa: Vec<PairKappa>,
}

/// Cohen's κ of paired category labels (`0..k`).
pub fn cohen_kappa(pairs: &[(usize, usize)], k: usize) -> Option<f64> {
    if pairs.is_empty() {
        return None;
    }
    let n = pairs.len() as f64;
    let mut conf = vec![vec![0f64; k]; k];
    for &(a, b) in pairs {
        conf[a][b] += 1.0;
    }
    let po = (0..k).map(|i| conf[i][i]).sum::<f64>() / n;
    let pe = (0..k).map(|i| conf[i].iter().sum::<f64>() * (0..k).map(|j| conf[j][i]).sum::<f64>()).sum::<f64>() / (n * n);
    (pe < 1.0).then(|| (po - pe) / (1.0 - pe))
}

fn percentile(sorted: &[u64], q: f64) -> Option<u64> {
    if sorted.is_empty() {
        return None;
    }
    // nearest rank
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some(sorted[rank - 1])
}

/// Candidate labels (not skips) of one annotator, by candidate pair id.
fn candidate_labels(answers: &[&Answer]) -> HashMap<u64, f32> {
    answers.iter().filter(|a| a.kind == ItemKind::Candidate).filter_map(|a| a.label().map(|l| (a.pair_id, l))).collect()
}

/// The report of a journal's records.
pub fn report(records: &[Record]) -> Report {
    let names = annotators(records);
    let mut per = Vec::new();
    let mut labels = Vec::new();
    for name in &names {
        let answers = answers_of(records, name);
        let mine = candidate_labels(&answers);
        let mut r = AnnotatorReport {
            annotator: name.clone(),
            answers: answers.len() as u64,
            labelled: mine.len() as u64,
            skipped: 0,
            equal: 0,
            undos: records.iter().filter(|r| matches!(r, Record::Undo(u) if &u.annotator == name)).count() as u64,
            median_ms: None,
            p90_ms: None,
            gold: Agreement::default(),
            repeats: Agreement::default(),
            teacher: Agreement::default(),
        };
        let mut ms: Vec<u64> = answers.iter().map(|a| a.ms).collect();
        ms.sort_unstable();
        r.median_ms = percentile(&ms, 0.5);
        r.p90_ms = percentile(&ms, 0.9);
        for a in &answers {
            let label = a.label();
            match a.kind {
                ItemKind::Candidate => {
                    r.skipped += u64::from(label.is_none());
                    r.equal += u64::from(label == Some(0.5));
                    if let (Some(l), Some(e)) = (label, a.expected) {
                        r.teacher.add(l, e);
                    }
                }
                ItemKind::Gold => {
                    if let (Some(l), Some(e)) = (label, a.expected) {
                        r.gold.add(l, e);
                    }
                }
                ItemKind::Repeat => {
                    if let (Some(l), Some(&first)) = (label, mine.get(&a.pair_id)) {
                        r.repeats.add(l, first);
                    }
                }
            }
        }
        per.push(r);
        labels.push(mine);
    }
    let mut kappa = Vec::new();
    for i in 0..names.len() {
        for j in i + 1..names.len() {
            let mut ids: Vec<u64> = labels[i].keys().filter(|id| labels[j].contains_key(id)).copied().collect();
            ids.sort_unstable();
            let pairs: Vec<(usize, usize)> = ids.iter().map(|id| (category(labels[i][id]), category(labels[j][id]))).collect();
            let agreed = pairs.iter().filter(|(a, b)| a == b).count();
            kappa.push(PairKappa {
                a: names[i].clone(),
                b: names[j].clone(),
                common: pairs.len() as u64,
                agreement: (!pairs.is_empty()).then(|| agreed as f64 / pairs.len() as f64),
                kappa: cohen_kappa(&pairs, 3),
            });
        }
    }
    Report { annotators: per, kappa }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kappa_of_the_textbook_example() {
        // Cohen's κ article (Wikipedia, "Simple example"): 50 proposals, both yes 20, A yes
        // B no 5, A no B yes 10, both no 15: p_o = 0.7, p_e = 0.5, κ = 0.4.
        let mut pairs = vec![(0, 0); 20];
        pairs.extend(vec![(0, 1); 5]);
        pairs.extend(vec![(1, 0); 10]);
        pairs.extend(vec![(1, 1); 15]);
        assert!((cohen_kappa(&pairs, 2).unwrap() - 0.4).abs() < 1e-12);
        // perfect agreement on one category only: p_e = 1, undefined
        assert_eq!(cohen_kappa(&[(1, 1), (1, 1)], 3), None);
        // the second example there: 60/100 agree, p_e = 0.54 → κ = 0.1304
        let mut p = vec![(0, 0); 45];
        p.extend(vec![(0, 1); 15]);
        p.extend(vec![(1, 0); 25]);
        p.extend(vec![(1, 1); 15]);
        assert!((cohen_kappa(&p, 2).unwrap() - 0.06 / 0.46).abs() < 1e-12);
    }

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<u64> = (1..=10).collect();
        assert_eq!(percentile(&v, 0.5), Some(5));
        assert_eq!(percentile(&v, 0.9), Some(9));
        assert_eq!(percentile(&[7], 0.9), Some(7));
    }
}
