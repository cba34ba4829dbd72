use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

pub fn fixture(rel: &str) -> PathBuf {
    root().join("fixtures").join(rel)
}

pub fn python() -> PathBuf {
    let p = std::env::var_os("PBRL_PYTHON").map(PathBuf::from).unwrap_or_else(|| root().join("tools/.venv/bin/python"));
    assert!(p.exists(), "{} not found: run tools/setup.sh first (or set PBRL_PYTHON)", p.display());
    p
}

pub fn pbrl_data(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pbrl-data"));
    c.current_dir(root());
    for a in args {
        c.arg(a.as_ref());
    }
    c.output().expect("run pbrl-data")
}

/// Runs pbrl-data and requires success.
pub fn ok(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let out = pbrl_data(args);
    assert!(
        out.status.success(),
        "pbrl-data {:?} failed:\n{}",
        args.iter().map(|a| a.as_ref().to_string_lossy().into_owned()).collect::<Vec<_>>(),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs tools/check_store.py with `args` and requires it to pass.
pub fn check_store(args: &[&dyn AsRef<std::ffi::OsStr>]) {
    let mut c = Command::new(python());
    c.current_dir(root()).arg("tools/check_store.py");
    for a in args {
        c.arg(a.as_ref());
    }
    let out = c.output().expect("run python");
    assert!(
        out.status.success(),
        "check_store.py {:?} failed:\n{}{}",
        args.iter().map(|a| a.as_ref().to_string_lossy().into_owned()).collect::<Vec<_>>(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs a Python snippet with the venv's interpreter and returns stdout.
pub fn py(code: &str, args: &[&dyn AsRef<std::ffi::OsStr>]) -> String {
    let mut c = Command::new(python());
    c.current_dir(root()).arg("-c").arg(code);
    for a in args {
        c.arg(a.as_ref());
    }
    let out = c.output().expect("run python");
    assert!(out.status.success(), "python failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

pub fn tmp() -> tempfile::TempDir {
    tempfile::Builder::new().prefix("pbrl-test-").tempdir().unwrap()
}

/// Every file under `dir` with its bytes, relative names sorted.
pub fn tree_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    fn walk(base: &Path, d: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                out.push((p.strip_prefix(base).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// Runs pbrl-data with `env` set (a `None` value removes the variable).
pub fn pbrl_data_env(env: &[(&str, Option<&std::ffi::OsStr>)], args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pbrl-data"));
    c.current_dir(root());
    for (k, v) in env {
        match v {
            Some(v) => c.env(k, v),
            None => c.env_remove(k),
        };
    }
    for a in args {
        c.arg(a.as_ref());
    }
    c.output().expect("run pbrl-data")
}

/// A store converted from a D4RL file (written by h5py: 20 steps, time limits at steps 9 and
/// 19) whose next observations are independent draws, so they break inside each episode
/// (`next_obs[t] != obs[t + 1]`): a store holds it, a frame-per-state format cannot.
pub fn gap_store(dir: &Path) -> PathBuf {
    let gap = dir.join("gap.hdf5");
    py(
        "import h5py,numpy as np,sys\nr=np.random.default_rng(0)\nwith h5py.File(sys.argv[1],'w') as f:\n  f['observations']=r.normal(size=(20,3)).astype('f4')\n  f['next_observations']=r.normal(size=(20,3)).astype('f4')\n  f['actions']=r.normal(size=(20,2)).astype('f4')\n  f['rewards']=r.normal(size=20).astype('f4')\n  f['terminals']=np.zeros(20,bool)\n  t=np.zeros(20,bool); t[9]=t[19]=True; f['timeouts']=t",
        &[&gap],
    );
    let store = dir.join("gap-store");
    ok(&[&"convert", &gap, &"-o", &store]);
    store
}

/// Copies `src` (a file or a directory) to `dst`.
pub fn copy_tree(src: &Path, dst: &Path) {
    if src.is_dir() {
        std::fs::create_dir_all(dst).unwrap();
        for e in std::fs::read_dir(src).unwrap() {
            let e = e.unwrap();
            copy_tree(&e.path(), &dst.join(e.file_name()));
        }
    } else {
        std::fs::copy(src, dst).unwrap();
    }
}
