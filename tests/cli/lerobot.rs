//! LeRobot datasets in and out. fixtures/lerobot/pick was written by the `lerobot-dataset`
//! package's own writer (tools/make_lerobot_fixture.py; pick.json holds the frames it was
//! fed); exports are loaded back by its `LeRobotDataset` (tools/lerobot_check.py in
//! tools/.venv-lerobot), and stores are checked against tools/check_store.py's reading of
//! the dataset with pyarrow alone.
use crate::util::*;
use std::path::{Path, PathBuf};

fn lerobot_python() -> PathBuf {
    let p = root().join("tools/.venv-lerobot/bin/python");
    assert!(p.exists(), "{} not found: run tools/setup.sh first", p.display());
    p
}

/// The frames `LeRobotDataset` loads from `dataset`, as tools/lerobot_check.py writes them.
fn load_in_lerobot(dataset: &Path, out: &Path) -> serde_json::Value {
    let o = std::process::Command::new(lerobot_python())
        .current_dir(root())
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_DATASETS_OFFLINE", "1")
        .env("HF_HOME", out.parent().unwrap().join("hf-home"))
        .args(["tools/lerobot_check.py".as_ref(), dataset.as_os_str(), out.as_os_str()])
        .output()
        .unwrap();
    assert!(o.status.success(), "LeRobotDataset did not load {}: {}", dataset.display(), String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap()
}

/// Runs `code` with the LeRobot venv's Python, offline, with a fresh `datasets` cache under
/// `scratch` (a rewritten file is never answered from a stale copy); returns its stdout and
/// requires success.
fn lerobot_py(code: &str, args: &[&Path], scratch: &Path) -> String {
    let cache = tempfile::Builder::new().prefix("hf-cache-").tempdir_in(scratch).unwrap();
    let o = std::process::Command::new(lerobot_python())
        .current_dir(root())
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_DATASETS_OFFLINE", "1")
        .env("HF_HOME", scratch.join("hf-home"))
        .env("HF_DATASETS_CACHE", cache.path())
        .arg("-c")
        .arg(code)
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "python (LeRobot venv) failed:\n{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn frames(v: &serde_json::Value) -> &Vec<serde_json::Value> {
    v.as_array().or_else(|| v["frames"].as_array()).expect("a list of frames")
}

#[test]
fn lerobot_datasets_come_in_as_pyarrow_reads_them() {
    let dir = tmp();
    let pick = fixture("lerobot/pick");
    for name in ["store", "store.mcap"] {
        let s = dir.path().join(name);
        let j: serde_json::Value = serde_json::from_slice(&ok(&[&"convert", &pick, &"-o", &s, &"--json"]).stdout).unwrap();
        assert_eq!((j["output"]["episodes"].as_u64(), j["output"]["transitions"].as_u64()), (Some(3), Some(98)), "{j}");
        assert_eq!(j["inputs"][0]["format"], "lerobot");
        assert!(j["inputs"][0]["notes"].to_string().contains("observation.images.wrist"), "the camera feature left out is said: {j}");
        check_store(&[&"compare", &"--store", &s, &"--format", &"lerobot", &pick]);
    }
    // The image feature is the store's frames: the PNG bytes lerobot wrote, frame for frame.
    let same = py(
        "import sys, glob, pyarrow.parquet as pq\nsys.path.insert(0, 'tools')\nfrom check_store import read_store\n_, _, eps = read_store(sys.argv[2])\nimg = pq.read_table(sys.argv[1] + '/data/chunk-000/file-000.parquet', columns=['observation.images.wrist']).column(0).to_pylist()\ngot = [f for e in eps for f in e['frames']]\nprint(len(got), got == [i['bytes'] for i in img])",
        &[&pick, &dir.path().join("store")],
    );
    assert_eq!(same.trim(), "98 True");
    let m = pbrl_store::StoreReader::open(&dir.path().join("store.mcap")).unwrap();
    assert_eq!(m.manifest().frames, Some(pbrl_store::Frames { encoding: "png".into(), source: "observation.images.wrist".into() }));
    assert_eq!(m.manifest().version, 3);
    // inspect shows what a dataset and its store are made of, before and after converting
    for p in [pick.clone(), dir.path().join("store")] {
        let text = String::from_utf8(ok(&[&"inspect", &p]).stdout).unwrap();
        assert!(text.contains("obs from     observation.state [6] (shoulder_pan.pos, shoulder_lift.pos"), "{text}");
        assert!(text.contains("action from  action [2] (dx, dy)") && text.contains("frames       png from observation.images.wrist"), "{text}");
        assert!(text.contains("episodes     3") && text.contains("transitions  98"), "{text}");
    }
    // The manifest keeps the features' layout and names.
    let r = pbrl_store::StoreReader::open(&dir.path().join("store")).unwrap();
    let l = &r.manifest().extra["lerobot"];
    assert_eq!(l["fps"], 10.0);
    assert_eq!(l["robot_type"], "so100");
    assert_eq!(l["obs_features"][0]["name"], "observation.state");
    assert_eq!(l["obs_features"][0]["names"][5], "gripper.pos");
    assert_eq!(l["action_feature"]["names"], serde_json::json!(["dx", "dy"]));
    // Sources are the tasks, in the fixture's own order of episodes.
    let sources: Vec<String> = r.index().iter().map(|e| e.source.clone()).collect();
    let want: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(fixture("lerobot/pick.json")).unwrap()).unwrap();
    let tasks: Vec<&str> = want["episodes"].as_array().unwrap().iter().map(|e| e["tasks"][0].as_str().unwrap()).collect();
    assert_eq!(sources, tasks, "episode tasks");

    // The same dataset in the v2.1 layout (one file per episode, tasks.jsonl), as the v3.0
    // converter of lerobot reads it: the same store.
    let v21 = dir.path().join("pick-v21");
    py(
        r#"
import json, os, shutil, sys, pyarrow.parquet as pq, pyarrow.compute as pc
src, dst = sys.argv[1], sys.argv[2]
os.makedirs(dst + '/meta'); os.makedirs(dst + '/data/chunk-000')
t = pq.read_table(src + '/data/chunk-000/file-000.parquet').drop_columns(['observation.images.wrist'])
for e in range(3):
    pq.write_table(t.filter(pc.equal(t['episode_index'], e)), dst + f'/data/chunk-000/episode_{e:06d}.parquet')
info = json.load(open(src + '/meta/info.json'))
info['codebase_version'] = 'v2.1'
del info['features']['observation.images.wrist']
json.dump(info, open(dst + '/meta/info.json', 'w'))
tt = pq.read_table(src + '/meta/tasks.parquet').to_pydict()
with open(dst + '/meta/tasks.jsonl', 'w') as f:
    for i, task in zip(tt['task_index'], tt['__index_level_0__']):
        print(json.dumps({'task_index': i, 'task': task}), file=f)
"#,
        &[&pick, &v21],
    );
    let s21 = dir.path().join("store-v21");
    ok(&[&"convert", &v21, &"-o", &s21]);
    check_store(&[&"compare", &"--store", &s21, &"--format", &"lerobot", &v21]);
    let read = |s: &Path| pbrl_store::StoreReader::open(s).unwrap().episodes().unwrap().map(|e| e.unwrap()).collect::<Vec<_>>();
    let mut v30 = read(&dir.path().join("store"));
    for e in &mut v30 {
        e.frames = None; // the v2.1 copy was made without its image feature
    }
    assert_eq!(read(&s21), v30);
}

#[test]
fn lerobot_exports_load_in_lerobot_and_come_back_unchanged() {
    let dir = tmp();
    let pick = fixture("lerobot/pick");
    let store = dir.path().join("store");
    ok(&[&"convert", &pick, &"-o", &store]);
    let out = dir.path().join("pick-out");
    let j: serde_json::Value = serde_json::from_slice(&ok(&[&"convert", &store, &"-o", &out, &"--to", &"lerobot", &"--json"]).stdout).unwrap();
    // a store read from LeRobot loses nothing going back, its camera included
    assert_eq!(j["output"]["dropped"], serde_json::json!([]), "{j}");
    // Every frame LeRobotDataset loads equals what the fixture's writer was fed.
    let got = load_in_lerobot(&out, &dir.path().join("out.json"));
    let want: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(fixture("lerobot/pick.json")).unwrap()).unwrap();
    assert_eq!(frames(&got).len(), 98);
    assert_eq!(frames(&got), frames(&want), "frames differ from the fixture's");
    assert_eq!(got["fps"], 10);
    // Converted in again: the same episodes as the first store, bit for bit.
    let back = dir.path().join("back");
    ok(&[&"convert", &out, &"-o", &back]);
    check_store(&[&"compare", &"--store", &back, &"--format", &"lerobot", &out]);
    let read = |s: &Path| {
        let r = pbrl_store::StoreReader::open(s).unwrap();
        r.episodes().unwrap().map(|e| e.unwrap()).collect::<Vec<_>>()
    };
    let first = read(&store);
    assert!(first.iter().all(|e| e.frames.as_ref().is_some_and(|f| f.len() == e.len())), "the image feature came in as frames");
    // the camera frames too: the same PNG bytes
    assert_eq!(read(&back), first);
    // LeRobotDataset's images of the export equal those of the fixture, and the image
    // statistics agree with lerobot's own (meta/stats.json of the fixture) where lerobot's are
    // right: min, max and mean exactly, quantiles within its 5000-bin histogram's resolution;
    // the std is numpy's over every frame (lerobot-dataset 0.4.4 squares uint8 pixels in
    // uint8, so its per-episode image std is 0 and its pooled one only the spread of means)
    let check = r#"
import sys, json, logging, warnings, numpy as np
logging.disable(logging.CRITICAL); warnings.filterwarnings('ignore')
from ledataset.datasets.lerobot_dataset import LeRobotDataset
fixture, out = sys.argv[1:3]
key = 'observation.images.wrist'
a, b = LeRobotDataset('pbrl/a', root=fixture), LeRobotDataset('pbrl/b', root=out)
ims = [a[i][key].numpy() for i in range(len(a))]
assert len(a) == len(b) == 98 and all(np.array_equal(x, b[i][key].numpy()) for i, x in enumerate(ims))
theirs, ours = json.load(open(fixture + '/meta/stats.json'))[key], json.load(open(out + '/meta/stats.json'))[key]
assert json.load(open(out + '/meta/info.json'))['features'][key] == {'dtype': 'image', 'shape': [24, 32, 3], 'names': ['height', 'width', 'channels']}
for k in ('min', 'max', 'mean', 'count'):
    assert np.allclose(theirs[k], ours[k], rtol=0, atol=1e-12), (k, theirs[k], ours[k])
for k in ('q01', 'q10', 'q50', 'q90', 'q99'):
    assert np.allclose(theirs[k], ours[k], rtol=0, atol=1e-3), (k, theirs[k], ours[k])
# every episode has fewer than 100 frames, so every frame is sampled: the pooled std is the
# population std over all pixels of all frames, per channel
px = np.stack(ims).transpose(1, 0, 2, 3).reshape(3, -1)
assert np.allclose(np.array(ours['std']).ravel(), px.std(axis=1), rtol=0, atol=1e-6), (ours['std'], px.std(axis=1))
print('ok')
"#;
    assert_eq!(lerobot_py(check, &[&pick, &out], dir.path()).trim(), "ok");
}

#[test]
fn any_store_exports_to_lerobot_with_its_statistics() {
    let dir = tmp();
    // IPL's Meta-World log: success flags, a true termination and time-limit ends
    let store = dir.path().join("store");
    ok(&[&"convert", &fixture("ipl/mw_drawer_open.npz"), &"-o", &store, &"--env", &"metaworld:drawer-open-v3"]);
    let out = dir.path().join("mw");
    let j: serde_json::Value = serde_json::from_slice(&ok(&[&"convert", &store, &"-o", &out, &"--to", &"lerobot", &"--fps", &"80", &"--json"]).stdout).unwrap();
    let got = load_in_lerobot(&out, &dir.path().join("out.json"));
    let r = pbrl_store::StoreReader::open(&store).unwrap();
    let eps: Vec<_> = r.episodes().unwrap().map(|e| e.unwrap()).collect();
    let f = frames(&got);
    assert_eq!(f.len() as u64, r.manifest().transitions);
    assert_eq!(got["fps"], 80);
    let mut k = 0;
    let mut lost = 0;
    for (e, ep) in eps.iter().enumerate() {
        for t in 0..ep.len() {
            let fr = &f[k];
            k += 1;
            assert_eq!((fr["episode_index"].as_u64(), fr["frame_index"].as_u64()), (Some(e as u64), Some(t as u64)));
            let floats = |v: &serde_json::Value| v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect::<Vec<f32>>();
            assert_eq!(floats(&fr["state"]), ep.obs[t * ep.obs_dim..(t + 1) * ep.obs_dim]);
            assert_eq!(floats(&fr["action"]), ep.action[t * ep.action_dim..(t + 1) * ep.action_dim]);
            assert_eq!(fr["reward"].as_f64().unwrap() as f32, ep.reward[t]);
            assert_eq!(fr["done"].as_bool().unwrap(), ep.terminated[t]);
        }
        let d = ep.obs_dim;
        lost += usize::from(ep.next_obs[(ep.len() - 1) * d..] != ep.obs[(ep.len() - 1) * d..]);
    }
    assert!(lost > 0);
    assert!(j["output"]["dropped"].to_string().contains(&format!("{lost} episodes' last next observation")), "{j}");
    // meta/stats.json against numpy over every frame (the quantiles are lerobot's way of
    // aggregating: the count-weighted mean of the episodes' own quantiles).
    let check = py(
        r#"
import json, sys, numpy as np, pyarrow.parquet as pq, glob
root = sys.argv[1]
stats = json.load(open(root + '/meta/stats.json'))
t = pq.read_table(sorted(glob.glob(root + '/data/*/*.parquet'))).to_pydict()
ep = np.asarray(t['episode_index'])
for key in ('observation.state', 'action', 'next.reward'):
    x = np.asarray(t[key], dtype=np.float64).reshape(len(ep), -1)
    s = stats[key]
    assert np.allclose(s['mean'], x.mean(0), rtol=1e-9, atol=1e-12), key
    assert np.allclose(s['std'], x.std(0), rtol=1e-7, atol=1e-9), key
    assert np.array_equal(np.asarray(s['min']), x.min(0)) and np.array_equal(np.asarray(s['max']), x.max(0)), key
    assert s['count'] == [len(ep)], key
    q = sum(np.quantile(x[ep == e], 0.9, axis=0) * (ep == e).sum() for e in np.unique(ep)) / len(ep)
    assert np.allclose(s['q90'], q, rtol=1e-9, atol=1e-12), key
print('ok')
"#,
        &[&out],
    );
    assert_eq!(check.trim(), "ok");
}

#[test]
fn bad_lerobot_inputs_fail_in_one_line_and_leave_nothing() {
    let dir = tmp();
    let pick = fixture("lerobot/pick");
    // Broken copies of the fixture, each made with pyarrow / json.
    let make = |name: &str, code: &str| -> PathBuf {
        let d = dir.path().join(name);
        py(&format!("import shutil, sys, json, pyarrow as pa, pyarrow.parquet as pq\nshutil.copytree(sys.argv[1], sys.argv[2])\nroot = sys.argv[2]\ninfo_p = root + '/meta/info.json'\ndata_p = root + '/data/chunk-000/file-000.parquet'\n{code}"), &[&pick, &d]);
        d
    };
    let edit_info = |edit: &str| format!("info = json.load(open(info_p))\n{edit}\njson.dump(info, open(info_p, 'w'))");
    let edit_data = |edit: &str| format!("t = pq.read_table(data_p)\n{edit}\npq.write_table(t, data_p)");
    let cases: Vec<(PathBuf, &str)> = vec![
        (make("no-action", &edit_info("del info['features']['action']")), "no 'action' feature"),
        (make("old-version", &edit_info("info['codebase_version'] = 'v1.6'")), "codebase_version 'v1.6' is not read"),
        (make("frames-count", &edit_info("info['total_frames'] = 99")), "total_frames is 99"),
        (make("no-reward-column", &edit_data("t = t.drop_columns(['next.reward'])")), "no column 'next.reward'"),
        (make("wide-state", &edit_info("info['features']['observation.state']['shape'] = [7]")), "holds 6 numbers per frame"),
        (
            make("frame-jump", &edit_data("fi = t.column('frame_index').to_pylist(); fi[5] = 6\nt = t.set_column(t.schema.get_field_index('frame_index'), 'frame_index', pa.array(fi, pa.int64()))")),
            "jumps from frame 4 to frame 6",
        ),
        (
            make("nan", &edit_data("r = t.column('next.reward').to_pylist(); r[3] = float('nan')\nt = t.set_column(t.schema.get_field_index('next.reward'), 'next.reward', pa.array(r, pa.float32()))")),
            "next.reward is NaN at episode 0 frame 3",
        ),
        (make("cut", "b = open(data_p, 'rb').read(); open(data_p, 'wb').write(b[: len(b) // 2])"), "not a readable parquet file"),
        (make("no-data", "shutil.rmtree(root + '/data'); import os; os.mkdir(root + '/data')"), "no parquet files"),
    ];
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    for (input, expect) in &cases {
        let r = pbrl_data(&[&"convert", input, &"-o", &out_dir.join("store")]);
        let stderr = String::from_utf8_lossy(&r.stderr).into_owned();
        let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(r.status.code(), Some(1), "{}: {stderr}", input.display());
        assert_eq!(lines.len(), 1, "one line expected: {stderr}");
        assert!(lines[0].contains(expect), "'{expect}' not in: {stderr}");
        assert!(lines[0].contains(&input.file_name().unwrap().to_string_lossy().into_owned()), "the input is named: {stderr}");
        let left: Vec<_> = std::fs::read_dir(&out_dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(left.is_empty(), "left behind by {stderr}: {left:?}");
    }
    // --fps belongs to the export
    let r = pbrl_data(&[&"convert", &pick, &"-o", &out_dir.join("store"), &"--fps", &"10"]);
    assert_eq!(r.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&r.stderr).contains("--fps is only for --to lerobot"));
    // a store whose next observations break inside an episode cannot be written as frames
    let gap_store = gap_store(dir.path());
    let r = pbrl_data(&[&"convert", &gap_store, &"-o", &out_dir.join("gap"), &"--to", &"lerobot"]);
    let stderr = String::from_utf8_lossy(&r.stderr).into_owned();
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("next_obs at step 0 differs") && stderr.lines().count() == 1, "{stderr}");
    assert!(std::fs::read_dir(&out_dir).unwrap().next().is_none(), "nothing left behind");
}

/// The static ffmpeg that imageio-ffmpeg (a dependency of the LeRobot venv) ships: the tests
/// need no system ffmpeg.
fn test_ffmpeg() -> PathBuf {
    let site = root().join("tools/.venv-lerobot/lib");
    let found = std::fs::read_dir(&site)
        .unwrap()
        .filter_map(|p| p.ok())
        .map(|p| p.path().join("site-packages/imageio_ffmpeg/binaries"))
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flatten()
        .filter_map(|p| p.ok())
        .map(|p| p.path())
        .find(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("ffmpeg-")));
    found.expect("imageio-ffmpeg's ffmpeg in tools/.venv-lerobot: run LEROBOT=1 tools/setup.sh")
}

/// A LeRobot dataset whose camera is a `video` feature (AV1 in one MP4 for both episodes,
/// written by LeRobot's writer): each step's frame is the video frame PyAV decodes for that
/// data frame (LeRobot's 'pyav' decoding: `LeRobotDataset` itself cannot decode here, its
/// fallback calls `torchvision.io.VideoReader`, which torchvision 0.28 no longer has), within
/// JPEG re-encoding, and nearer it than the neighbouring frame; without an ffmpeg the video is left out with a note; a named ffmpeg
/// that does not run, or a cut video, is a one-line error with nothing written.
#[test]
fn lerobot_video_frames_come_in_as_lerobot_decodes_them() {
    let dir = tmp();
    let d = dir.path();
    let video = fixture("lerobot/video");
    let ff = test_ffmpeg();
    let store = d.join("store");
    let o = pbrl_data_env(&[("PBRL_FFMPEG", Some(ff.as_os_str()))], &[&"convert", &video, &"-o", &store]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let check = r#"
import sys, io, json, numpy as np
sys.path.insert(0, 'tools')
from check_store import read_store
from PIL import Image
import av, pyarrow.parquet as pq
video, store = sys.argv[1:3]
manifest, _, eps = read_store(store)
assert manifest['frames'] == {'encoding': 'jpeg', 'source': 'observation.images.top'}, manifest['frames']
# the video decoded by PyAV (LeRobot's own 'pyav' backend), each episode's frames from its
# from_timestamp in meta/episodes on
with av.open(video + '/videos/observation.images.top/chunk-000/file-000.mp4') as c:
    decoded = [f.to_ndarray(format='rgb24').astype(float) for f in c.decode(video=0)]
theirs = []
for m in pq.read_table(video + '/meta/episodes/chunk-000/file-000.parquet').to_pylist():
    start = round(m['videos/observation.images.top/from_timestamp'] * 10)
    theirs += decoded[start:start + m['length']]
ours = [np.asarray(Image.open(io.BytesIO(f)).convert('RGB')).astype(float) for e in eps for f in e['frames']]
assert len(ours) == len(theirs) == 23, (len(ours), len(theirs))
own = [np.abs(a - b).mean() for a, b in zip(ours, theirs)]
# each frame against the next one of its episode (14 + 9 frames), which must be further
other = [np.abs(ours[i] - theirs[i + 1]).mean() if i + 1 not in (14, 23) else float('inf') for i in range(23)]
assert all(o < n for o, n in zip(own, other)), [(i, o, n) for i, (o, n) in enumerate(zip(own, other)) if o >= n]
own, other = max(own), min(other)
print(json.dumps({'own': own, 'other': other}))
"#;
    let stdout = lerobot_py(check, &[&video, &store], d);
    let j: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    let (own, other) = (j["own"].as_f64().unwrap(), j["other"].as_f64().unwrap());
    assert!(own < 2.5 && other > own, "mean abs difference to LeRobot's own frame {own}, to the next frame {other}");
    // and out again: the JPEG frames as an image feature that LeRobotDataset decodes to the
    // pixels PIL decodes from the store's bytes
    let out = d.join("video-out");
    ok(&[&"convert", &store, &"-o", &out, &"--to", &"lerobot"]);
    let check = r#"
import sys, io, logging, warnings, numpy as np
logging.disable(logging.CRITICAL); warnings.filterwarnings('ignore')
sys.path.insert(0, 'tools')
from check_store import read_store
from PIL import Image
from ledataset.datasets.lerobot_dataset import LeRobotDataset
store, out = sys.argv[1:3]
_, _, eps = read_store(store)
want = [np.asarray(Image.open(io.BytesIO(f)).convert('RGB')) for e in eps for f in e['frames']]
ds = LeRobotDataset('pbrl/v', root=out)
got = [(ds[i]['observation.images.top'].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8) for i in range(len(ds))]
assert len(got) == len(want) == 23 and all(np.array_equal(a, b) for a, b in zip(got, want))
print('ok')
"#;
    assert_eq!(lerobot_py(check, &[&store, &out], d).trim(), "ok");
    // no ffmpeg: the store without frames, and the note saying why
    let plain = d.join("plain");
    let o = pbrl_data_env(&[("PBRL_FFMPEG", None), ("PATH", Some("".as_ref()))], &[&"convert", &video, &"-o", &plain]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("video feature 'observation.images.top' not carried: no ffmpeg"), "{}", String::from_utf8_lossy(&o.stderr));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(plain.join("manifest.json")).unwrap()).unwrap();
    assert!(m.get("frames").is_none(), "{m}");
    // a named ffmpeg that does not run; a video cut short
    let cut = d.join("cut");
    copy_tree(&video, &cut);
    let mp4 = cut.join("videos/observation.images.top/chunk-000/file-000.mp4");
    let bytes = std::fs::read(&mp4).unwrap();
    std::fs::write(&mp4, &bytes[..bytes.len() / 2]).unwrap();
    // an episode whose from_timestamp lies past the video's end
    let late = d.join("late");
    copy_tree(&video, &late);
    py(
        "import sys, pyarrow as pa, pyarrow.parquet as pq\np = sys.argv[1] + '/meta/episodes/chunk-000/file-000.parquet'\nt = pq.read_table(p)\nk = 'videos/observation.images.top/from_timestamp'\nt = t.set_column(t.schema.get_field_index(k), k, pa.array([0.0, 50.0]))\npq.write_table(t, p)",
        &[&late],
    );
    for (name, ffmpeg, input, want) in [
        ("no-ffmpeg", d.join("nope").into_os_string(), &video, "does not run as ffmpeg"),
        ("cut", ff.clone().into_os_string(), &cut, "file-000.mp4"),
        ("late", ff.clone().into_os_string(), &late, "the video has 23 frames and ends before frame 500, where episode 1 starts"),
    ] {
        let out = d.join(format!("{name}-out"));
        let o = pbrl_data_env(&[("PBRL_FFMPEG", Some(ffmpeg.as_os_str()))], &[&"convert", input, &"-o", &out]);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{name}: {e}");
        assert!(e.trim().lines().count() == 1 && e.contains(want), "{name}: {e}");
        assert!(!out.exists(), "{name}: output written");
    }
}

/// A store whose frames change size cannot be one LeRobot image feature: a one-line error
/// naming the episode and step, and nothing written.
#[test]
fn frames_of_two_sizes_do_not_export_to_lerobot() {
    let dir = tmp();
    let hex = py("import io, sys\nfrom PIL import Image\nfor w in (8, 9):\n    b = io.BytesIO(); Image.new('RGB', (w, 6), (10, 20, 30)).save(b, format='PNG'); print(b.getvalue().hex())", &[]);
    let pngs: Vec<Vec<u8>> = hex.lines().map(|l| (0..l.len()).step_by(2).map(|i| u8::from_str_radix(&l[i..i + 2], 16).unwrap()).collect()).collect();
    let store = dir.path().join("store");
    let frames = pbrl_store::Frames { encoding: "png".into(), source: "camera".into() };
    let mut w = pbrl_store::StoreWriter::create(&store, pbrl_store::StoreWriterOptions::new(1, 1).with_frames(Some(frames))).unwrap();
    for (id, png) in pngs.iter().enumerate() {
        let mut ep = pbrl_store::Episode::new(id as u64, "s", 1, 1);
        for t in 0..3 {
            ep.push_step(&[t as f32], &[0.0], 0.0, &[t as f32 + 1.0], false, t == 2, None);
        }
        ep.next_obs[2] = 2.0;
        ep.frames = Some(vec![png.clone(); 3]);
        w.write_episode(&ep).unwrap();
    }
    w.finish().unwrap();
    let out = dir.path().join("out");
    let o = pbrl_data(&[&"convert", &store, &"-o", &out, &"--to", &"lerobot"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.trim().lines().count() == 1 && e.contains("episode 1 step 0: a 9x6 frame, the first is 8x6"), "{e}");
    assert!(!out.exists());
}
