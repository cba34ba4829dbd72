//! Every reader: the store holds exactly what the source holds (checked in Python).
use crate::util::*;

fn convert_and_check(format: &str, inputs: &[&str], extra: &[&str]) {
    let dir = tmp();
    for out_name in ["store", "store.mcap"] {
        let out = dir.path().join(out_name);
        let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"convert"];
        let paths: Vec<_> = inputs.iter().map(|i| fixture(i)).collect();
        for p in &paths {
            args.push(p);
        }
        args.push(&"-o");
        args.push(&out);
        for e in extra {
            args.push(e);
        }
        ok(&args);
        let mut check: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"compare", &"--store", &out, &"--format", &format];
        for e in extra.chunks(2) {
            if matches!(e[0], "--env" | "--source" | "--episode-len") {
                check.push(&e[0]);
                check.push(&e[1]);
            }
        }
        for p in &paths {
            check.push(p);
        }
        check_store(&check);
        // the manifest's content hash is the one Python computes from what it reads
        check_store(&[&"content-hash", &"--store", &out]);
    }
}

/// The content hash (manifest `content_sha256`) is the data's, not the store's: a Parquet and
/// an MCAP store of one input, and a store converted from a store, record the same one; a
/// store with other episodes records another. Recomputed by tools/check_store.py from what
/// pyarrow and the mcap reader read, with camera frames (LeRobot) and simulator states (a
/// Meta-World collection) too.
#[test]
fn the_content_hash_is_the_datas_whatever_the_store() {
    let dir = tmp();
    let d = dir.path();
    let hash = |store: &std::path::Path| -> String {
        let j: serde_json::Value = serde_json::from_slice(&ok(&[&"inspect", &"--json", &store]).stdout).unwrap();
        let h = j["content_sha256"].as_str().unwrap_or_else(|| panic!("inspect shows no content_sha256: {j}")).to_string();
        assert_eq!(h.len(), 64);
        check_store(&[&"content-hash", &"--store", &store]);
        h
    };
    let input = fixture("lire/np2_p4_ends_seed0.pkl");
    let (p, m, back) = (d.join("p"), d.join("m.mcap"), d.join("back"));
    ok(&[&"convert", &input, &"-o", &p, &"-q"]);
    ok(&[&"convert", &input, &"-o", &m, &"-q"]);
    ok(&[&"convert", &m, &"-o", &back, &"-q"]);
    let h = hash(&p);
    assert_eq!((hash(&m), hash(&back)), (h.clone(), h.clone()));
    // --verify recomputes it from the episodes: equal here; a manifest whose hash is not the
    // data's (a store changed after it was written) is a one-line error naming the store
    for store in [&p, &m] {
        let j: serde_json::Value = serde_json::from_slice(&ok(&[&"inspect", &"--verify", &"--json", store]).stdout).unwrap();
        assert_eq!(j["verified"].as_str(), Some(h.as_str()), "{j}");
    }
    let changed = d.join("changed");
    ok(&[&"convert", &input, &"-o", &changed, &"-q"]);
    let mpath = changed.join("manifest.json");
    let text = std::fs::read_to_string(&mpath).unwrap().replace(&h, &"0".repeat(64));
    std::fs::write(&mpath, text).unwrap();
    let r = pbrl_data(&[&"inspect", &"--verify", &changed]);
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.code() == Some(1) && e.trim().lines().count() == 1 && e.contains("do not match the manifest's content_sha256") && e.contains(&*changed.to_string_lossy()), "{e}");
    let sub = d.join("sub");
    ok(&[&"filter", &p, &"--where", &"episode_id > 0", &"-o", &sub, &"-q"]);
    assert_ne!(hash(&sub), h, "other episodes, another hash");
    let frames = d.join("frames");
    ok(&[&"convert", &fixture("lerobot/pick"), &"-o", &frames, &"-q"]);
    hash(&frames);
    let states = d.join("states");
    ok(&[&"collect", &"--env", &"metaworld:drawer-open-v3", &"--recipe", &"random", &"--episodes", &"2", &"-o", &states, &"-q"]);
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(states.join("manifest.json")).unwrap()).unwrap();
    assert!(m["sim_state"].is_object(), "{m}");
    hash(&states);
}

#[test]
fn lire_dones_mark_episode_ends_numpy2_protocol4() {
    convert_and_check("lire-pickle", &["lire/np2_p4_ends_seed0.pkl"], &[]);
}

#[test]
fn lire_several_seed_files_into_one_store() {
    convert_and_check("lire-pickle", &["lire/np2_p4_ends_seed0.pkl", "lire/np2_p3_ends_seed1.pkl"], &["--env", "metaworld:drawer-open-v3"]);
}

#[test]
fn lire_terminations_only_protocol5_column_shaped() {
    convert_and_check("lire-pickle", &["lire/np2_p5_terminations.pkl"], &[]);
}

#[test]
fn lire_numpy1_protocol2_float64_continuity() {
    convert_and_check("lire-pickle", &["lire/np1_p2_continuity_f64.pkl"], &["--source", "expert"]);
}

#[test]
fn lire_numpy1_protocol4_fixed_length_fallback() {
    convert_and_check("lire-pickle", &["lire/np1_p4_fixed_length.pkl"], &[]);
}

#[test]
fn lire_dones_inside_episodes_protocol2_numpy2() {
    convert_and_check("lire-pickle", &["lire/np2_p2_dones_inside.pkl"], &[]);
}

#[test]
fn ipl_npz_compressed_with_discount_and_success() {
    convert_and_check("ipl-npz", &["ipl/mw_drawer_open.npz"], &[]);
}

#[test]
fn ipl_npz_plain_with_cut_last_episode() {
    convert_and_check("ipl-npz", &["ipl/plain_cut.npz"], &["--chunk-rows", "7"]);
}

#[test]
fn d4rl_with_next_observations() {
    convert_and_check("d4rl-hdf5", &["d4rl/hopper_like.hdf5"], &[]);
}

#[test]
fn d4rl_without_next_observations_small_chunks() {
    // Blocks of 7 rows put episode ends and the look-ahead row on block edges.
    convert_and_check("d4rl-hdf5", &["d4rl/no_next_obs.hdf5"], &["--chunk-rows", "7"]);
}

#[test]
fn minari_dataset_written_by_minari() {
    convert_and_check("minari", &["minari/pendulum-random-v0"], &[]);
}

#[test]
fn mcap_written_by_python_mcap_protobuf() {
    convert_and_check("mcap", &["mcap/foreign_python.mcap"], &[]);
}

#[test]
fn inspect_reports_boundary_semantics_and_counts() {
    let out = ok(&[&"inspect", &fixture("lire/np2_p5_terminations.pkl"), &"--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["inputs"][0]["boundaries"], "dones-mark-terminations");
    // independently: count episodes and terminations with numpy
    let expect = py(
        "import pickle,sys,numpy as np\nd=pickle.load(open(sys.argv[1],'rb'))\nnx,o=d['next_observations'],d['observations']\nb=(~np.all(nx[:-1]==o[1:],axis=1)).sum()+1\nt=int(np.asarray(d['dones']).sum())\nprint(b,t,len(o))",
        &[&fixture("lire/np2_p5_terminations.pkl")],
    );
    let nums: Vec<u64> = expect.split_whitespace().map(|x| x.parse().unwrap()).collect();
    assert_eq!(v["episodes"], nums[0]);
    assert_eq!(v["terminated"], nums[1]);
    assert_eq!(v["transitions"], nums[2]);

    let dir = tmp();
    let store = dir.path().join("s");
    ok(&[&"convert", &fixture("ipl/mw_drawer_open.npz"), &"-o", &store, &"--source", &"expert"]);
    let out = ok(&[&"inspect", &store, &"--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let expect = py(
        "import numpy as np,sys\nz=np.load(sys.argv[1])\nd=z['done'];s=z['success'];starts=np.r_[0,np.flatnonzero(d)[:-1]+1]\nends=np.flatnonzero(d)\nsucc=[s[a+1:b+1].any() for a,b in zip(starts,ends)]\nr=[z['reward'][a+1:b+1].astype(np.float64).sum() for a,b in zip(starts,ends)]\nprint(np.mean(succ), min(r), max(r))",
        &[&fixture("ipl/mw_drawer_open.npz")],
    );
    let nums: Vec<f64> = expect.split_whitespace().map(|x| x.parse().unwrap()).collect();
    assert!((v["success_rate"].as_f64().unwrap() - nums[0]).abs() < 1e-12);
    assert!((v["return"]["min"].as_f64().unwrap() - nums[1]).abs() < 1e-6);
    assert!((v["return"]["max"].as_f64().unwrap() - nums[2]).abs() < 1e-6);
    assert_eq!(v["sources"]["expert"]["episodes"], 3);
    let human = String::from_utf8(ok(&[&"inspect", &store]).stdout).unwrap();
    assert!(human.contains("done-marks-last-entry") && human.contains("expert"), "{human}");
}

#[test]
fn quiet_convert_prints_only_the_notes_each_naming_its_file() {
    let dir = tmp();
    let input = fixture("lire/np2_p2_dones_inside.pkl");
    let loud = ok(&[&"convert", &input, &"-o", &dir.path().join("a")]);
    let loud = String::from_utf8_lossy(&loud.stderr).into_owned();
    assert!(loud.contains("episodes,") && loud.contains("boundaries:"), "{loud}");
    assert!(loud.contains("  note: ") && loud.contains("dones fall inside"), "{loud}");
    let quiet = ok(&[&"-q", &"convert", &input, &"-o", &dir.path().join("b")]);
    let quiet = String::from_utf8_lossy(&quiet.stderr).into_owned();
    let lines: Vec<&str> = quiet.lines().collect();
    assert!(!lines.is_empty(), "the note must survive --quiet");
    for l in &lines {
        assert!(l.starts_with(&format!("{}: note: ", input.display())), "{quiet}");
    }
}
