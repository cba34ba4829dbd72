//! `pbrl-data query` and `filter`: every result checked against duckdb computing the same
//! thing on the same files, on both store flavours.
use crate::util::*;
use std::path::{Path, PathBuf};

/// A 7-episode store from two sources (success flags on one), its MCAP twin, and a
/// preference set over it.
fn stores(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let s = dir.join("store");
    ok(&[&"convert", &fixture("ipl/mw_drawer_open.npz"), &fixture("lire/np2_p4_ends_seed0.pkl"), &"-o", &s, &"--env", &"metaworld:drawer-open-v3", &"--group-rows", &"100"]);
    let m = dir.join("store.mcap");
    ok(&[&"convert", &s, &"-o", &m]);
    let p = dir.join("prefs.parquet");
    ok(&[&"pairs", &s, &"-n", &"40", &"--segment-len", &"10", &"--teacher", &"stochastic", &"--seed", &"3", &"-o", &p]);
    (s, m, p)
}

fn query_json(path: &Path, sql: &str) -> Vec<serde_json::Map<String, serde_json::Value>> {
    let out = ok(&[&"query", &path, &sql, &"--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)));
    v.as_array().unwrap().iter().map(|r| r.as_object().unwrap().clone()).collect()
}

/// Rows of a duckdb query (over views `episodes`, `transitions` of a Parquet store, or
/// `pairs` of a preference set), as JSON.
fn duckdb(store: Option<&Path>, prefs: Option<&Path>, sql: &str) -> Vec<serde_json::Map<String, serde_json::Value>> {
    let code = "import duckdb,json,sys,math\nstore,prefs,sql=sys.argv[1],sys.argv[2],sys.argv[3]\nc=duckdb.connect()\nif store: c.execute(f\"CREATE VIEW episodes AS SELECT * FROM '{store}/episodes.parquet'\"); c.execute(f\"CREATE VIEW transitions AS SELECT * FROM '{store}/transitions/*.parquet'\")\nif prefs: c.execute(f\"CREATE VIEW pairs AS SELECT * FROM '{prefs}'\")\nr=c.execute(sql)\ncols=[d[0] for d in r.description]\nprint(json.dumps([dict(zip(cols,[None if isinstance(v,float) and math.isnan(v) else v for v in row])) for row in r.fetchall()]))";
    let s = store.map(|p| p.display().to_string()).unwrap_or_default();
    let p = prefs.map(|p| p.display().to_string()).unwrap_or_default();
    let out = py(code, &[&s, &p, &sql]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    v.as_array().unwrap().iter().map(|r| r.as_object().unwrap().clone()).collect()
}

/// Same rows, values compared positionally (column names may differ between engines);
/// floats to 1e-9 relative (summation order differs).
fn same_rows(ours: &[serde_json::Map<String, serde_json::Value>], theirs: &[serde_json::Map<String, serde_json::Value>], what: &str) {
    assert_eq!(ours.len(), theirs.len(), "{what}: {} rows vs duckdb's {}", ours.len(), theirs.len());
    assert!(!ours.is_empty(), "{what}: empty result");
    for (a, b) in ours.iter().zip(theirs) {
        assert_eq!(a.len(), b.len(), "{what}: columns {a:?} vs {b:?}");
        for (x, y) in a.values().zip(b.values()) {
            match (x.as_f64(), y.as_f64()) {
                // A float32 column prints as its shortest f32 text here, as f64 from duckdb.
                (Some(x), Some(y)) => assert!((x as f32 == y as f32 && (x - y).abs() <= 1e-6 * y.abs().max(1e-30)) || (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1.0), "{what}: {x} vs duckdb's {y}"),
                _ => assert_eq!(x, y, "{what}: {a:?} vs duckdb {b:?}"),
            }
        }
    }
}

#[test]
fn queries_equal_duckdb_on_both_flavours() {
    let dir = tmp();
    let (s, m, p) = stores(dir.path());
    let cases = [
        (
            "SELECT source, COUNT(*) AS episodes, AVG(CAST(success AS DOUBLE)) AS success, AVG(\"return\") AS return_mean, SUM(length) AS steps FROM episodes GROUP BY source ORDER BY source",
            "success rate and return by source",
        ),
        ("SELECT episode_id, \"return\" FROM episodes WHERE \"return\" > 300 AND NOT truncated ORDER BY episode_id", "a filter over episodes"),
        ("SELECT MIN(obs[1]) AS lo1, MAX(obs[1]) AS hi1, MIN(obs[39]) AS lo39, MAX(next_obs[4]) AS hi4, AVG(action[2]) AS a2 FROM transitions", "per-dimension ranges"),
        (
            "SELECT e.source, AVG(t.reward) AS r, COUNT(*) AS n, SUM(CAST(t.success AS DOUBLE)) AS succ FROM transitions t JOIN episodes e ON t.episode_id = e.episode_id GROUP BY e.source ORDER BY e.source",
            "mean reward by source over transitions",
        ),
        ("SELECT episode_id, MAX(step) AS last, SUM(reward) AS ret FROM transitions WHERE step >= 10 GROUP BY episode_id ORDER BY episode_id", "per-episode aggregation with a pushed-down predicate"),
    ];
    for (sql, what) in cases {
        let theirs = duckdb(Some(&s), None, sql);
        same_rows(&query_json(&s, sql), &theirs, &format!("{what} (Parquet)"));
        same_rows(&query_json(&m, sql), &theirs, &format!("{what} (MCAP)"));
    }
    let sql = "SELECT teacher, AVG(CAST(label = 0.5 AS DOUBLE)) AS ties, COUNT(*) AS pairs, AVG(ABS(return_0 - return_1)) AS gap FROM pairs GROUP BY teacher ORDER BY teacher";
    same_rows(&query_json(&p, sql), &duckdb(None, Some(&p), sql), "ties by teacher");

    // inspect's per-source summary (a polars group-by) against duckdb's.
    let sql = "SELECT source, COUNT(*) AS episodes, SUM(length) AS transitions, AVG(\"return\") AS return_mean, AVG(CAST(success AS DOUBLE)) AS success_rate FROM episodes GROUP BY source ORDER BY source";
    for store in [&s, &m] {
        let v: serde_json::Value = serde_json::from_slice(&ok(&[&"inspect", store, &"--json"]).stdout).unwrap();
        let ours: Vec<serde_json::Map<String, serde_json::Value>> = v["sources"]
            .as_object()
            .unwrap()
            .iter()
            .map(|(name, x)| {
                let mut row = serde_json::Map::new();
                row.insert("source".into(), name.clone().into());
                for k in ["episodes", "transitions", "return_mean", "success_rate"] {
                    row.insert(k.into(), x[k].clone());
                }
                row
            })
            .collect();
        same_rows(&ours, &duckdb(Some(&s), None, sql), "inspect's per-source summary");
    }

    // CSV and Parquet outputs carry the same rows.
    let sql = "SELECT source, COUNT(*) AS n FROM episodes GROUP BY source ORDER BY source";
    let csv = String::from_utf8(ok(&[&"query", &s, &sql, &"--csv"]).stdout).unwrap();
    assert_eq!(csv.trim(), "source,n\nmw_drawer_open,3\nnp2_p4_ends_seed0,4", "{csv}");
    let out = dir.path().join("r.parquet");
    ok(&[&"query", &s, &sql, &"-o", &out]);
    let back = py("import pyarrow.parquet as pq,sys\nt=pq.read_table(sys.argv[1]).to_pylist()\nprint(';'.join(f\"{r['source']}={r['n']}\" for r in t))", &[&out]);
    assert_eq!(back.trim(), "mw_drawer_open=3;np2_p4_ends_seed0=4");
    // The table a newcomer sees.
    let table = String::from_utf8(ok(&[&"query", &s, &sql]).stdout).unwrap();
    assert!(table.contains("mw_drawer_open") && table.contains("shape: (2, 2)"), "{table}");
}

/// (id, obs bits, reward bits, flags) of each episode.
fn episode_rows(store: &Path) -> Vec<(u64, String, Vec<u32>, Vec<u32>, Vec<bool>, Option<Vec<bool>>)> {
    let r = pbrl_store::StoreReader::open(store).unwrap();
    r.episodes()
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (e.episode_id, e.source.clone(), e.obs.iter().chain(&e.next_obs).chain(&e.action).map(|x| x.to_bits()).collect(), e.reward.iter().map(|x| x.to_bits()).collect(), e.terminated.iter().chain(&e.truncated).copied().collect(), e.success.clone())
        })
        .collect()
}

#[test]
fn filters_keep_what_duckdb_selects_and_compose() {
    let dir = tmp();
    let (s, m, _) = stores(dir.path());
    let all = episode_rows(&s);
    let preds = ["source = 'mw_drawer_open' AND success", "\"return\" > 300", "episode_id % 2 = 0", "length >= 60 AND NOT terminated"];
    for (k, pred) in preds.iter().enumerate() {
        let want: Vec<u64> = duckdb(Some(&s), None, &format!("SELECT episode_id FROM episodes WHERE {pred} ORDER BY episode_id")).iter().map(|r| r["episode_id"].as_u64().unwrap()).collect();
        assert!(!want.is_empty() && want.len() < all.len(), "{pred}: a test predicate must select a proper subset ({want:?})");
        for (input, out_name) in [(&s, format!("f{k}.mcap")), (&m, format!("f{k}"))] {
            let out = dir.path().join(&out_name);
            ok(&[&"filter", input, &"--where", pred, &"-o", &out]);
            let got = episode_rows(&out);
            let expect: Vec<_> = all.iter().filter(|e| want.contains(&e.0)).cloned().collect();
            assert!(got == expect, "{pred} from {}: episodes {:?} vs {want:?}", input.display(), got.iter().map(|e| e.0).collect::<Vec<_>>());
            // Index and statistics recomputed, checked by other engines.
            let parquet = if out.is_dir() { out.clone() } else {
                let p = dir.path().join(format!("{out_name}.check"));
                ok(&[&"convert", &out, &"-o", &p]);
                p
            };
            check_store(&[&"engines", &"--store", &out]);
            let stats = py("import pyarrow.parquet as pq,numpy as np,json,sys,glob\nroot=sys.argv[1]\nm=json.load(open(root+'/manifest.json'))\nt=pq.read_table(sorted(glob.glob(root+'/transitions/*.parquet')))\no=np.array(t.column('obs').combine_chunks().flatten().to_numpy(),dtype=np.float64).reshape(-1,m['obs_dim'])\nassert m['transitions']==len(o) and m['episodes']==len(set(t.column('episode_id').to_pylist()))\nassert np.allclose(m['obs_mean'],o.mean(0),rtol=1e-9,atol=1e-9) and np.allclose(m['obs_std'],o.std(0),rtol=1e-7,atol=1e-9)\nprint(len(m['filters']))", &[&parquet]);
            assert_eq!(stats.trim(), "1");
        }
    }
    // A filter of a filter equals one filter with both predicates.
    let (a, b, ab) = (dir.path().join("a"), dir.path().join("ab2"), dir.path().join("ab"));
    ok(&[&"filter", &s, &"--where", &preds[2], &"-o", &a]);
    ok(&[&"filter", &a, &"--where", &preds[1], &"-o", &b]);
    ok(&[&"filter", &s, &"--where", &format!("({}) AND ({})", preds[2], preds[1]), &"-o", &ab]);
    assert!(episode_rows(&b) == episode_rows(&ab), "filter of a filter differs from the conjunction");
    let a_manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(b.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(a_manifest["filters"].as_array().unwrap().len(), 2, "both predicates recorded");
    let (mb, mab): (serde_json::Value, serde_json::Value) = (a_manifest, serde_json::from_str(&std::fs::read_to_string(ab.join("manifest.json")).unwrap()).unwrap());
    for k in ["episodes", "transitions", "obs_mean", "obs_std"] {
        assert_eq!(mb[k], mab[k], "{k}");
    }
}

#[test]
fn bad_queries_and_filters_fail_in_one_line_and_write_nothing() {
    let dir = tmp();
    let (s, m, _) = stores(dir.path());
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let o = |n: &str| out_dir.join(n).into_os_string();
    let (s, m) = (s.into_os_string(), m.into_os_string());
    let cases: Vec<(Vec<std::ffi::OsString>, &str)> = vec![
        (vec!["query".into(), s.clone(), "SELEC * FROM episodes".into()], "sql"),
        (vec!["query".into(), s.clone(), "SELECT no_such_column FROM episodes".into()], "no_such_column"),
        (vec!["query".into(), m.clone(), "SELECT * FROM no_such_table".into()], "no_such_table"),
        (vec!["query".into(), s.clone(), "SELECT obs FROM transitions".into(), "--csv".into()], "csv"),
        (vec!["query".into(), s.clone(), "SELECT 1".into(), "-o".into(), o("r.csv")], "must end in .parquet"),
        (vec!["query".into(), "no/such/store".into(), "SELECT 1".into()], "no such file"),
        (vec!["filter".into(), s.clone(), "--where".into(), "length > 100000".into(), "-o".into(), o("f")], "matches no episode"),
        (vec!["filter".into(), m.clone(), "--where".into(), "nonsense_col = 1".into(), "-o".into(), o("f")], "nonsense_col"),
        (vec!["filter".into(), s.clone(), "--where".into(), "length >".into(), "-o".into(), o("f.mcap")], "sql"),
        (vec!["filter".into(), "no/such/store".into(), "--where".into(), "true".into(), "-o".into(), o("f")], "no/such/store"),
    ];
    for (args, expect) in cases {
        let full: Vec<&dyn AsRef<std::ffi::OsStr>> = args.iter().map(|a| a as &dyn AsRef<std::ffi::OsStr>).collect();
        let r = pbrl_data(&full);
        let stderr = String::from_utf8_lossy(&r.stderr).into_owned();
        let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(r.status.code(), Some(1), "{args:?}: {stderr}");
        assert_eq!(lines.len(), 1, "{args:?}: one line expected: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(lines[0].to_lowercase().contains(&expect.to_lowercase()), "{args:?}: '{expect}' not in: {stderr}");
        let left: Vec<_> = std::fs::read_dir(&out_dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(left.is_empty(), "left behind: {left:?}");
    }
}
