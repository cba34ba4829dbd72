//! Peak memory is bounded by the read block / row group, not by the input; a pickle needs
//! about one copy of its arrays. Inputs are generated here at two sizes with numpy/h5py.
use crate::util::*;
use std::path::Path;

// Even the small input fills the writer's pipeline (~10 row groups of 8192 against at most
// 2 × workers + 1 in flight), so the comparison is steady state against steady state: with
// 40k rows (5 groups) the small run never held a full pipeline and the large one looked
// ~6 MiB "bigger" for that alone.
const SMALL: usize = 80_000;
const LARGE: usize = 320_000;

fn make_inputs(dir: &Path, n: usize) {
    py(
        "import sys,numpy as np,h5py,pickle\nd,n=sys.argv[1],int(sys.argv[2])\nrng=np.random.default_rng(n)\nT=200\nw=np.cumsum(rng.normal(size=(n+n//T,17)).astype(np.float32),axis=0)\nkeep=np.ones(len(w),bool);keep[T::T+1]=False\nobs=np.empty((n,17),np.float32);nxt=np.empty((n,17),np.float32)\nfor e in range(n//T):\n  s=e*(T+1);obs[e*T:(e+1)*T]=w[s:s+T];nxt[e*T:(e+1)*T]=w[s+1:s+T+1]\nact=rng.uniform(-1,1,(n,6)).astype(np.float32);rew=rng.normal(size=n).astype(np.float32)\nto=np.zeros(n,bool);to[T-1::T]=True\nwith h5py.File(d+'/d4rl.hdf5','w') as f:\n  f['observations']=obs;f['next_observations']=nxt;f['actions']=act;f['rewards']=rew;f['terminals']=np.zeros(n,bool);f['timeouts']=to\npickle.dump(dict(observations=obs,actions=act,next_observations=nxt,rewards=rew,dones=to.astype(np.float32)),open(d+'/lire.pkl','wb'),protocol=4)\nW=np.concatenate([w[e*(T+1):(e+1)*(T+1)] for e in range(n//T)])\nA=np.zeros((len(W),6),np.float32);R=np.zeros(len(W),np.float32);D=np.zeros(len(W),bool)\nfor e in range(n//T):\n  s=e*(T+1);A[s+1:s+T+1]=act[e*T:(e+1)*T];R[s+1:s+T+1]=rew[e*T:(e+1)*T];D[s+T]=True\nnp.savez_compressed(d+'/ipl.npz',obs=W,action=A,reward=R,done=D,discount=np.ones(len(W),np.float32))",
        &[&dir, &n.to_string()],
    );
}

/// The smallest peak RSS of three runs of `convert ARGS -o OUT` (OUT removed before each).
/// One run's peak moves with how glibc's arenas and its adaptive mmap threshold happen to
/// reuse the encoder threads' freed buffers: on one 320k-row input single runs measured
/// 37–52 MiB (small input: 33–39). A cost that grows with the input is in every run, so
/// the minimum keeps that signal and drops the timing noise. (Measured, min of 3: D4RL
/// 46 → 52 MiB from 80k to 320k rows and 56 at 960k: a slow residue, inside libhdf5's
/// reads or the allocator, not in our buffers — heaptrack shows the peak heap in the row
/// groups in flight. Since 2026-12-25 an HDF5 input is read by a child process
/// (`pbrl_ingest::hdf5_process`) and the D4RL figure is the parent's peak plus the child's,
/// an upper bound of the two together: 68 → 68 MiB, where one process measured 48 → 51.)
fn peak(out: &Path, args: &[&dyn AsRef<std::ffi::OsStr>]) -> u64 {
    (0..3)
        .map(|_| {
            if out.exists() {
                if out.is_dir() { std::fs::remove_dir_all(out) } else { std::fs::remove_file(out) }.unwrap();
            }
            let mut all: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"convert", &"--json"];
            all.extend_from_slice(args);
            all.push(&"-o");
            all.push(&out);
            let o = ok(&all);
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            v["peak_rss_bytes"].as_u64().expect("peak_rss_bytes reported on Linux")
        })
        .min()
        .unwrap()
}

const MIB: u64 = 1 << 20;

#[test]
fn peak_memory_does_not_grow_with_the_input() {
    let (small, large) = (tmp(), tmp());
    make_inputs(small.path(), SMALL);
    make_inputs(large.path(), LARGE);
    let raw_growth = ((LARGE - SMALL) * (17 * 2 + 6 + 1) * 4) as u64;
    let mut report = Vec::new();
    for (name, extra) in [("d4rl.hdf5", vec!["--chunk-rows", "16384"]), ("ipl.npz", vec![])] {
        let mut p = Vec::new();
        for d in [&small, &large] {
            let out = d.path().join(format!("{name}.store"));
            let input = d.path().join(name);
            let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&input];
            for e in &extra {
                args.push(e);
            }
            p.push(peak(&out, &args));
        }
        report.push(format!("{name}: {} MiB -> {} MiB", p[0] / MIB, p[1] / MIB));
        // The input grows by ~46 MiB of raw arrays; peak RSS may move by noise only.
        assert!(p[1] < p[0] + 12 * MIB, "{name}: peak RSS grew from {} to {} MiB (input grew {} MiB)", p[0] / MIB, p[1] / MIB, raw_growth / MIB);
    }
    // Store inputs: convert the large Parquet store to MCAP and back.
    let mut p = Vec::new();
    for d in [&small, &large] {
        let pq = d.path().join("d4rl.hdf5.store");
        let mc = d.path().join("x.mcap");
        let back = d.path().join("back");
        p.push((peak(&mc, &[&pq]), peak(&back, &[&mc])));
    }
    report.push(format!("parquet->mcap: {} -> {} MiB, mcap->parquet: {} -> {} MiB", p[0].0 / MIB, p[1].0 / MIB, p[0].1 / MIB, p[1].1 / MIB));
    assert!(p[1].0 < p[0].0 + 12 * MIB, "{report:?}");
    assert!(p[1].1 < p[0].1 + 12 * MIB, "{report:?}");
    // A pickle is memory-mapped: about one copy of its arrays, plus a fixed overhead.
    let pkl = large.path().join("lire.pkl");
    let size = std::fs::metadata(&pkl).unwrap().len();
    let pk = peak(&large.path().join("lire.store"), &[&pkl]);
    report.push(format!("pickle of {} MiB: peak {} MiB", size / MIB, pk / MIB));
    assert!(pk < size + size / 4 + 48 * MIB, "{report:?}");
    eprintln!("{}", report.join("\n"));
}
