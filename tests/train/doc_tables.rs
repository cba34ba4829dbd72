//! The hand-written results files quote their CSVs correctly: `tools/check_doc_tables.py`
//! recomputes every marked table from the `results.csv` it names. First the check itself, on
//! a file written here with numbers worked out by hand, then the committed files.
use super::{python, root};
use std::process::Command;

fn check(paths: &[&std::path::Path]) -> (bool, String) {
    let o = Command::new(python()).current_dir(root()).arg("tools/check_doc_tables.py").args(paths).output().unwrap();
    (o.status.success(), format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr)))
}

const CSV: &str = "dataset,env,labels,algorithm,seed,steps,final_success,best_success,final_return,best_return,reward_heldout_accuracy,wall_seconds,resumed
d-r0,metaworld:dial-turn-v3,1000,iql,0,10,0.84,1,1,1,0.9,1,false
d-r0,metaworld:dial-turn-v3,1000,iql,1,10,0.64,0.72,1,1,0.9,1,false
d-r0,metaworld:dial-turn-v3,1000,iql,2,10,0.76,0.8,1,1,0.9,1,false
d-r0.5,metaworld:dial-turn-v3,1000,pt-iql,0,10,0.2,0.44,1,1,0.9,1,false
d-r0.5,metaworld:dial-turn-v3,500,pt-iql,0,10,0.3,0.3,1,1,0.9,1,false
";

fn doc(table: &str) -> String {
    format!("# t, whose tables carry a `<!-- check-table … -->` marker\n\n<!-- check-table csv=r/results.csv where=labels:1000 row=dataset:d-r{{}} col=algorithm:IQL=iql,PT+IQL=pt-iql cell=final_success,best_success -->\n\n{table}\ntext after\n")
}

#[test]
fn quoted_tables_are_checked_against_their_csv_and_the_committed_ones_agree() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("r")).unwrap();
    std::fs::write(dir.path().join("r/results.csv"), CSV).unwrap();
    let md = dir.path().join("doc.md");
    // by hand: seed 0 of iql at r0 is 84 (100); pt-iql at r0.5 (1000 labels only) 20 (44); the
    // mean of iql's 84, 64, 76 is 74.67, its population std √((9.33² + 10.67² + 1.33²)/3) = 8.22
    let good = "| r (note) | IQL | PT + IQL |\n|---|---|---|\n| 0.5 (half) | – | 20 (44) |\n| 0 | 74.7 ± 8.2 | queued |\n";
    std::fs::write(&md, doc(good)).unwrap();
    let (passed, out) = check(&[&md]);
    assert!(passed && out.contains("2 quoted cells checked in 1 files, 0 disagree"), "{out}");
    for (table, expected) in [
        // a wrong final, and a wrong best
        ("| r | PT + IQL |\n|---|---|\n| 0.5 | 21 (44) |\n", "21 quoted, r/results.csv has final_success = 20"),
        ("| r | PT + IQL |\n|---|---|\n| 0.5 | 20 (40) |\n", "40 quoted, r/results.csv has best_success = 44"),
        // rounding: 74.67 is 74.7, not 74.6; a std of another ddof (10.07 at ddof 1) is wrong
        ("| r | IQL |\n|---|---|\n| 0 | 74.6 ± 8.2 |\n", "gives 74.67 ± 8.219 over 3 runs"),
        ("| r | IQL |\n|---|---|\n| 0 | 74.7 ± 10.1 |\n", "gives 74.67 ± 8.219 over 3 runs"),
        // one number where three seeds match; a run the CSV does not have; a header unmapped
        ("| r | IQL |\n|---|---|\n| 0 | 84 (100) |\n", "quotes one run, 3 in r/results.csv match"),
        ("| r | IQL |\n|---|---|\n| 0.5 | 50 (50) |\n", "quotes one run, 0 in r/results.csv match"),
        ("| r | XQL |\n|---|---|\n| 0 | 50 |\n", "column 'XQL' is not in the marker's col= map"),
    ] {
        std::fs::write(&md, doc(table)).unwrap();
        let (passed, out) = check(&[&md]);
        assert!(!passed && out.contains(expected) && out.contains(&format!("{}:3:", md.display())), "{table}: expected {expected:?} in\n{out}");
    }
    // the committed results files
    let files: Vec<std::path::PathBuf> = std::fs::read_dir(root().join("docs/results")).unwrap().map(|e| e.unwrap().path()).filter(|p| p.extension().is_some_and(|x| x == "md")).collect();
    let refs: Vec<&std::path::Path> = files.iter().map(|p| p.as_path()).collect();
    let (passed, out) = check(&refs);
    assert!(passed, "{out}");
    let checked: usize = out.split_whitespace().next().unwrap().parse().unwrap();
    assert!(checked >= 20, "only {checked} quoted cells found in docs/results: {out}");
}
