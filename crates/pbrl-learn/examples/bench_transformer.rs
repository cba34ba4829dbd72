//! A training step of the Preference Transformer (and of DPPO's predictor, the same network
//! with its smoothness pairs) at the sizes plans train (1 layer, 256 wide, 4 heads, 256 pairs
//! of 25 steps, Meta-World's widths: obs 39, action 4), against the machine's fp32 matmul
//! throughput measured in the same rounds:
//!   cargo run --release -p pbrl-learn --example bench_transformer -- [ROUNDS (5)] [THREADS (1)]
//! It prints the step's time, its matmul work (counted from the layer sizes: forward, and
//! twice that for the backward), the throughput that work implies, and that throughput as a
//! share of the bound: how much of a PT or DPPO cell's time a faster implementation could
//! save at most.
use pbrl_learn::preference_transformer::{PreferenceTransformer, PtConfig, PtHead, Segments};
use std::time::Instant;
use tch::nn::OptimizerConfig;
use tch::{nn, Device, Kind, Tensor};

const OBS: i64 = 39;
const ACT: i64 = 4;
const LEN: i64 = 25;

fn segments(n: i64) -> Segments {
    Segments {
        obs: Tensor::randn([n, LEN, OBS], (Kind::Float, Device::Cpu)),
        action: Tensor::rand([n, LEN, ACT], (Kind::Float, Device::Cpu)) * 1.998 - 0.999,
        timestep: Tensor::arange_start(1, LEN + 1, (Kind::Int64, Device::Cpu)).unsqueeze(0).expand([n, LEN], false).contiguous(),
        mask: Tensor::ones([n, LEN], (Kind::Float, Device::Cpu)),
    }
}

/// Multiply-add work of one forward pass over `segs` segments, in FLOPs (2 per multiply-add).
fn forward_flops(cfg: &PtConfig, segs: f64) -> f64 {
    let (d, p, t) = (cfg.embd as f64, cfg.pref_dim as f64, LEN as f64);
    let tokens = segs * 2.0 * t;
    let embed = segs * t * (OBS + ACT) as f64 * d;
    let block = tokens * (3.0 * d * d + d * d + 8.0 * d * d) + segs * 2.0 * (2.0 * t) * (2.0 * t) * d; // qkv, proj, MLP; scores and values
    let head = match cfg.head {
        PtHead::PreferenceAttention => segs * t * d * (2.0 * p + 1.0) + segs * t * t * (p + 1.0),
        PtHead::Mlp => segs * t * (d * d / 2.0 + d / 2.0),
    };
    2.0 * (embed + cfg.layers as f64 * block + head)
}

fn main() {
    const USAGE: &str = "usage: bench_transformer [ROUNDS (5)] [THREADS (1)]\n\
        a Preference Transformer / DPPO predictor training step against the machine's fp32 matmul throughput";
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!("{USAGE}");
        return;
    }
    let arg = |i: usize, default: usize| match args.get(i).map(|s| s.parse::<usize>()) {
        None => default,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("bench_transformer: unexpected argument {:?} (ROUNDS and THREADS are positive integers)\n{USAGE}", args[i]);
            std::process::exit(2);
        }
    };
    if args.len() > 2 {
        eprintln!("bench_transformer: too many arguments\n{USAGE}");
        std::process::exit(2);
    }
    let (rounds, threads) = (arg(0, 5), arg(1, 1));
    pbrl_learn::configure_cpu(threads as i32, false).expect("cpu configuration");
    tch::manual_seed(0);
    // the bound: the block's widest product, [tokens, d] × [d, 4d], at the step's token count
    let (tokens, d) = (256 * 2 * LEN, PtConfig::default().embd);
    let (x, w) = (Tensor::randn([tokens, d], (Kind::Float, Device::Cpu)), Tensor::randn([d, 4 * d], (Kind::Float, Device::Cpu)));
    let bound = || {
        let t0 = Instant::now();
        for _ in 0..5 {
            let _ = x.matmul(&w);
        }
        5.0 * 2.0 * (tokens * d * 4 * d) as f64 / t0.elapsed().as_secs_f64() / 1e9
    };
    let pairs = 256i64;
    let (a, b) = (segments(pairs), segments(pairs));
    let y = Tensor::rand([pairs], (Kind::Float, Device::Cpu)).round();
    let smooth = (segments(pairs), segments(pairs));
    println!("{:<26} {:>9} {:>11} {:>10} {:>10} {:>8}", "model (256 pairs × 25)", "s/step", "GFLOP/step", "GFLOP/s", "bound", "share");
    for (name, cfg, smooth) in [("preference transformer", PtConfig::default(), None), ("dppo predictor", PtConfig::dppo(1.0, 5.0), Some(&smooth))] {
        let model = PreferenceTransformer::new(OBS as usize, ACT as usize, &cfg, Device::Cpu).expect("model");
        // per step: both segments of 256 pairs (and as many smoothness pairs), 3 × forward
        let segs = if smooth.is_some() { 4.0 } else { 2.0 } * pairs as f64;
        let flops = 3.0 * forward_flops(&cfg, segs);
        // the step of preference_transformer::train's loop: the loss, DPPO's smoothness term
        // where it has one, backward, AdamW
        let mut opt = nn::AdamW { beta1: 0.9, beta2: 0.999, wd: cfg.weight_decay, eps: 1e-8, amsgrad: false }.build(&model.vs, cfg.lr).expect("optimiser");
        let mut step = || {
            let mut loss = model.loss(&a, &b, &y, true);
            if let Some((s0, s1)) = smooth {
                loss = loss + (model.scores(s0, true) - model.scores(s1, true)).square().mean(Kind::Float) * cfg.smooth_weight;
            }
            opt.zero_grad();
            loss.backward();
            opt.step();
        };
        step(); // warm-up
        let (mut steps, mut bounds) = (Vec::new(), Vec::new());
        for _ in 0..rounds {
            let t0 = Instant::now();
            step();
            steps.push(t0.elapsed().as_secs_f64());
            bounds.push(bound());
        }
        steps.sort_by(f64::total_cmp);
        let step = steps[steps.len() / 2];
        let best_bound = bounds.iter().copied().fold(0.0, f64::max);
        let achieved = flops / step / 1e9;
        println!("{name:<26} {step:>9.3} {:>11.1} {achieved:>10.1} {best_bound:>10.1} {:>7.0} %", flops / 1e9, 100.0 * achieved / best_bound);
    }
    println!("(median step of {rounds} rounds, {threads} thread(s); bound: the best of [{tokens}×{d}]·[{d}×{}] fp32 products between the rounds)", 4 * d);
}
