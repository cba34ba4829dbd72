//! What denormal Adam moments cost an SAC update, and what `--flush-denormals` wins back.
//!
//! Late in a long SAC collection, the Adam moments of dead ReLU units (whose gradient is
//! exactly zero) decay into the denormal range: 18 % of the state at 190k steps of the 300k
//! drawer-open collection. This benchmark makes that state on purpose, on one thread, with the
//! collection's networks (obs 39, action 4, 3×256, batch 256):
//! - DEAD (default 0.1) of every hidden layer's units are killed by a bias of −1e4, so their
//!   incoming and outgoing weights get zero gradients, as a dead unit's do;
//! - every Adam moment is set to 1e-38 and one update is taken: the moments with a gradient
//!   become normal again, those without stay denormal (β₁ⁿ·1e-38 is denormal for n < 150).
//!
//! Then, in rounds of 40 updates each from the same starting state: the denormal state as it
//! is; the same with its denormals set to zero (what flushing makes of them: the reference);
//! the denormal state with FTZ/DAZ set. It prints each one's milliseconds per update (median
//! over rounds) and the ratios, measured in the same run.
//!
//!     cargo run --release --example bench_denormals -- [ROUNDS (5)] [DEAD (0.1)] [--json]
use pbrl_learn::agent::TransitionBatch;
use pbrl_learn::sac::{Sac, SacConfig};
use std::collections::HashMap;
use std::time::Instant;
use tch::{Device, Kind, Tensor};

const UPDATES: usize = 40;
/// The Adam step count the state is given: the 190k steps of the measured checkpoint.
const LATE: i64 = 190_000;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn denormal(t: &Tensor) -> Tensor {
    t.abs().lt(f32::MIN_POSITIVE as f64).logical_and(&t.ne(0.0))
}

fn main() {
    const USAGE: &str = "usage: bench_denormals [ROUNDS (5)] [DEAD (0.1)] [--json]\n\
        ms per SAC update with denormal Adam moments, with them zeroed, and with FTZ/DAZ";
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!("{USAGE}");
        return;
    }
    let json = args.iter().any(|a| a == "--json");
    let nums: Vec<&String> = args.iter().filter(|a| *a != "--json").collect();
    let bad = |a: &str| -> ! {
        eprintln!("bench_denormals: unexpected argument {a:?}\n{USAGE}");
        std::process::exit(2)
    };
    if nums.len() > 2 {
        bad(nums[2]);
    }
    let rounds = nums.first().map(|a| a.parse::<usize>().ok().filter(|&n| n > 0).unwrap_or_else(|| bad(a))).unwrap_or(5);
    let dead = nums.get(1).map(|a| a.parse::<f64>().ok().filter(|f| (0.0..1.0).contains(f)).unwrap_or_else(|| bad(a))).unwrap_or(0.1);
    // One thread: the mode is per thread and is switched between blocks on this one.
    pbrl_learn::configure_cpu(1, false).expect("cpu configuration");
    tch::manual_seed(0);
    let (od, ad, b) = (39i64, 4i64, 256i64);
    let cfg = SacConfig { batch: b as usize, ..Default::default() };
    let mut sac = Sac::new(od as usize, ad as usize, cfg, Device::Cpu).expect("SAC");
    let o = (Kind::Float, Device::Cpu);
    let batch = TransitionBatch { obs: Tensor::randn([b, od], o), action: Tensor::rand([b, ad], o) * 2.0 - 1.0, next_obs: Tensor::randn([b, od], o), reward_hat: Tensor::rand([b], o), not_done: Tensor::ones([b], o) };
    // dead units: every hidden bias (last dimension 256) of the critics and the actor
    tch::no_grad(|| {
        for vs in [&sac.q_vs, &sac.q_target_vs, &sac.pi_vs] {
            for (_, t) in vs.variables() {
                let w = *t.size().last().unwrap();
                // biases: [h] (actor) or [2, 1, h] (twin critics)
                if w == 256 && (t.dim() == 1 || (t.dim() == 3 && t.size()[1] == 1)) {
                    let _ = t.narrow(-1, 0, (dead * w as f64).round() as i64).fill_(-1e4);
                }
            }
        }
    });
    for _ in 0..3 {
        sac.update(&batch);
    }
    let (mut state, _) = sac.checkpoint();
    for (n, t) in state.iter_mut() {
        if n.starts_with("adam_") {
            *t = t.ones_like() * 1e-38;
        }
    }
    let map = |s: &[(String, Tensor)]| -> HashMap<String, Tensor> { s.iter().map(|(n, t)| (n.clone(), t.copy())).collect() };
    // late in a collection: Adam's bias corrections are 1 (early on, 1/(1 − β₂ᵗ) would lift
    // the moments back into the normal range before the square root)
    let steps = [LATE; 3];
    sac.restore(&map(&state), steps).expect("restore");
    sac.update(&batch);
    let (with_denormals, steps) = sac.checkpoint();
    let (mut count, mut total) = (0i64, 0i64);
    let zeroed: Vec<(String, Tensor)> = with_denormals
        .iter()
        .map(|(n, t)| {
            if n.starts_with("adam_") {
                let d = denormal(t);
                count += d.sum(Kind::Int64).int64_value(&[]);
                total += t.numel() as i64;
                (n.clone(), t.masked_fill(&d, 0.0))
            } else {
                (n.clone(), t.copy())
            }
        })
        .collect();
    let fraction = count as f64 / total as f64;
    let mut time = |state: &[(String, Tensor)], flush: bool| -> f64 {
        sac.restore(&map(state), steps).expect("restore");
        pbrl_learn::set_flush_denormals(flush).expect("x86-64");
        let t = Instant::now();
        for _ in 0..UPDATES {
            sac.update(&batch);
        }
        let ms = 1e3 * t.elapsed().as_secs_f64() / UPDATES as f64;
        pbrl_learn::set_flush_denormals(false).expect("x86-64");
        ms
    };
    let (mut slow, mut clean, mut flushed) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..rounds {
        slow.push(time(&with_denormals, false));
        clean.push(time(&zeroed, false));
        flushed.push(time(&with_denormals, true));
    }
    let (slow, clean, flushed) = (median(slow), median(clean), median(flushed));
    if json {
        println!("{}", serde_json::json!({"denormal_fraction": fraction, "dead_units": dead, "updates_per_round": UPDATES, "rounds": rounds, "ms_denormal": slow, "ms_zeroed": clean, "ms_flushed": flushed, "denormal_over_zeroed": slow / clean, "flushed_over_denormal": flushed / slow}));
    } else {
        println!("SAC update, batch 256, 3x256, 1 thread; {:.1} % of the Adam state denormal ({dead} of the hidden units dead)", 100.0 * fraction);
        println!("  denormal moments:            {slow:6.2} ms/update");
        println!("  the same moments zeroed:     {clean:6.2} ms/update  (denormal / zeroed = {:.2})", slow / clean);
        println!("  denormal moments, FTZ/DAZ:   {flushed:6.2} ms/update  (flushed / denormal = {:.2})", flushed / slow);
    }
}
