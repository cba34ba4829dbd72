//! `convert STORE --to d4rl-hdf5|minari|lire-pickle`: each export is loaded by the tools that
//! use the format (h5py as CORL reads D4RL keys, `minari.load_dataset`, `pickle.load`) and
//! must hold the store's episodes bit for bit; converted back it must give the store again
//! (sources and success flags where the format cannot carry them excepted, as documented).
use crate::util::*;
use std::path::{Path, PathBuf};

const EXPORTS: [(&str, &str); 3] = [("d4rl-hdf5", "x.hdf5"), ("minari", "pbrl/mixed-v0"), ("lire-pickle", "x.pkl")];

/// A store of 7 episodes from two sources: IPL's Meta-World log (success flags, one true
/// termination, two time-limit ends) and a LiRE buffer (no success flags, ends by dones).
fn mixed_store(dir: &Path) -> PathBuf {
    let s = dir.join("store");
    ok(&[&"convert", &fixture("ipl/mw_drawer_open.npz"), &fixture("lire/np2_p4_ends_seed0.pkl"), &"-o", &s, &"--env", &"metaworld:drawer-open-v3"]);
    s
}

fn export(store: &Path, format: &str, out: &Path) -> serde_json::Value {
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    let o = ok(&[&"convert", &store, &"-o", &out, &"--to", &format, &"--json"]);
    serde_json::from_slice(&o.stdout).unwrap()
}

/// Episodes of a store as (id, source, obs, action, reward, next_obs, terminated, truncated, success).
type Row = (u64, String, Vec<u32>, Vec<u32>, Vec<u32>, Vec<u32>, Vec<bool>, Vec<bool>, Option<Vec<bool>>);

fn episodes(store: &Path) -> Vec<Row> {
    let r = pbrl_store::StoreReader::open(store).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    r.episodes()
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (e.episode_id, e.source.clone(), bits(&e.obs), bits(&e.action), bits(&e.reward), bits(&e.next_obs), e.terminated.clone(), e.truncated.clone(), e.success.clone())
        })
        .collect()
}

#[test]
fn every_export_loads_in_its_tools_and_converts_back_to_the_store() {
    let dir = tmp();
    let store = mixed_store(dir.path());
    let mcap = dir.path().join("store.mcap");
    ok(&[&"convert", &store, &"-o", &mcap]);
    let original = episodes(&store);
    assert_eq!(original.len(), 7);
    for (format, name) in EXPORTS {
        for (flavour, input) in [("parquet", &store), ("mcap", &mcap)] {
            let out = dir.path().join(flavour).join(name);
            let summary = export(input, format, &out);
            assert_eq!(summary["output"]["episodes"], 7, "{format}: {summary}");
            assert_eq!(summary["output"]["transitions"], 560, "{format}: {summary}");
            assert!(summary["output"]["dropped"].to_string().contains("4 episodes without success flags"), "{format}: {summary}");
            check_store(&[&"export", &"--store", &input, &"--format", &format, &out]);

            // Back into a store: our reader's semantics checked by the independent one, then
            // equality with the original.
            let back = dir.path().join(format!("back-{format}-{flavour}"));
            ok(&[&"convert", &out, &"-o", &back]);
            check_store(&[&"compare", &"--store", &back, &"--format", &format, &out]);
            let got = episodes(&back);
            assert_eq!(got.len(), original.len(), "{format}");
            for (g, o) in got.iter().zip(&original) {
                assert_eq!((g.0, &g.2, &g.3, &g.4, &g.5, &g.6, &g.7), (o.0, &o.2, &o.3, &o.4, &o.5, &o.6, &o.7), "{format}: episode {} differs", o.0);
                // Episodes without flags come back as never successful; the rest unchanged.
                let want = o.8.clone().unwrap_or_else(|| vec![false; o.4.len()]);
                assert_eq!(g.8.as_ref(), Some(&want), "{format}: episode {} success", o.0);
                if format == "minari" {
                    assert_eq!(g.1, o.1, "minari keeps sources");
                }
            }
        }
    }
    // Minari keeps the environment id too.
    let back = pbrl_store::StoreReader::open(&dir.path().join("back-minari-parquet")).unwrap();
    assert_eq!(back.manifest().env.as_deref(), Some("metaworld:drawer-open-v3"));
}

#[test]
fn bad_exports_fail_in_one_line_and_leave_nothing() {
    let dir = tmp();
    let store = mixed_store(dir.path());
    // A D4RL file (written by h5py) whose next_observations break inside an episode: a store
    // can hold it, Minari cannot.
    let gap_store = gap_store(dir.path());
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let o = |name: &str| out_dir.join(name).into_os_string();
    let (s, g) = (store.clone().into_os_string(), gap_store.clone().into_os_string());
    let lire = fixture("lire/np2_p4_ends_seed0.pkl").into_os_string();
    let cases: Vec<(Vec<std::ffi::OsString>, &str)> = vec![
        (vec![s.clone(), s.clone(), "-o".into(), o("a.pkl"), "--to".into(), "lire-pickle".into()], "exports one pbrl store"),
        (vec![lire, "-o".into(), o("a.pkl"), "--to".into(), "lire-pickle".into()], "not a pbrl store"),
        (vec![s.clone(), "-o".into(), o("no-version"), "--to".into(), "minari".into()], "not a minari dataset id"),
        (vec![s.clone(), "-o".into(), o("x-v0"), "--to".into(), "minari".into(), "--dataset-id".into(), "a/b/c".into()], "not a minari dataset id"),
        (vec![s.clone(), "-o".into(), o("a.hdf5"), "--to".into(), "d4rl-hdf5".into(), "--env".into(), "dmc:walker-walk".into()], "--env does not apply"),
        (vec![s.clone(), "-o".into(), o("a.hdf5"), "--to".into(), "d4rl-hdf5".into(), "--dataset-id".into(), "a-v0".into()], "only for --to minari"),
        (vec![s.clone(), "-o".into(), o("missing/a.hdf5"), "--to".into(), "d4rl-hdf5".into()], "does not exist"),
        (vec![g, "-o".into(), o("gap-v0"), "--to".into(), "minari".into()], "next_obs at step"),
    ];
    for (args, expect) in cases {
        let mut full: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"convert"];
        full.extend(args.iter().map(|a| a as &dyn AsRef<std::ffi::OsStr>));
        let r = pbrl_data(&full);
        let stderr = String::from_utf8_lossy(&r.stderr).into_owned();
        let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(r.status.code(), Some(1), "{stderr}");
        assert_eq!(lines.len(), 1, "one line expected: {stderr}");
        assert!(lines[0].to_lowercase().contains(&expect.to_lowercase()), "'{expect}' not in: {stderr}");
        let left: Vec<_> = std::fs::read_dir(&out_dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(left.is_empty(), "left behind by {stderr}: {left:?}");
    }
    assert!(pbrl_data(&[&"convert", &gap_store, &"-o", &out_dir.join("gap.hdf5"), &"--to", &"d4rl-hdf5"]).status.success(), "D4RL can carry the gap");
    // An existing output is kept unless --force.
    let kept = out_dir.join("kept.pkl");
    std::fs::write(&kept, b"mine").unwrap();
    let r = pbrl_data(&[&"convert", &store, &"-o", &kept, &"--to", &"lire-pickle"]);
    assert_eq!(r.status.code(), Some(1));
    assert_eq!(std::fs::read(&kept).unwrap(), b"mine");
    ok(&[&"convert", &store, &"-o", &kept, &"--to", &"lire-pickle", &"--force"]);
    check_store(&[&"export", &"--store", &store, &"--format", &"lire-pickle", &kept]);
}
