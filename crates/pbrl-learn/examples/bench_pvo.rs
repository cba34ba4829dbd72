//! PVO step throughput at the paper's batch (256 transitions + 16 pairs × 2 × 25 steps,
//! Q/V/π 3×256, obs 39, action 4) against the machine's fp32 matmul throughput measured in
//! the same run, and against the time the step's matrix products alone take (the same
//! shapes, outputs preallocated, nothing else): the most any implementation built on these
//! GEMMs can reach.
//!
//!     cargo run --release -p pbrl-learn --example bench_pvo -- [STEPS] [THREADS]
//!     cargo run --release -p pbrl-learn --example bench_pvo -- serve [THREADS]
//!
//! `serve` prints `ready` after the warm-up, then answers one line per command read from
//! stdin: `step` (seconds per step over 10 steps), `products` (seconds per set of the step's
//! products over 10 sets), `bound` (GFLOPS of the bound's product over 30 products), `flops`
//! (the step's matmul work); `tools/bench_pvo.py` interleaves it chunk by chunk with the
//! PyTorch reference's own `serve` mode.
use pbrl_learn::agent::{SegmentPairBatch, TransitionBatch};
use pbrl_learn::agents::pvo::{Pvo, PvoConfig};
use std::time::Instant;
use tch::{Device, Kind, Tensor};

/// `(a, b, out)`, `out = a @ b`: the products of one network on `rows` rows — every layer's
/// forward product and, with `backward`, every layer's weight gradient and every layer's
/// input gradient but the first's (the inputs need none). `members` 2 is the twin Q (batched
/// products), 1 a plain MLP.
fn products(dims: &[i64], rows: i64, members: i64, backward: bool) -> Vec<(Tensor, Tensor, Tensor)> {
    let opts = (Kind::Float, Device::Cpu);
    let mk = |r: i64, c: i64| if members == 1 { Tensor::randn([r, c], opts) } else { Tensor::randn([members, r, c], opts) };
    let mut out = Vec::new();
    for (i, w) in dims.windows(2).enumerate() {
        let (inp, o) = (w[0], w[1]);
        out.push((mk(rows, inp), mk(inp, o), mk(rows, o)));
        if backward {
            out.push((mk(inp, rows), mk(rows, o), mk(inp, o)));
            if i > 0 {
                out.push((mk(rows, o), mk(o, inp), mk(rows, inp)));
            }
        }
    }
    out
}

fn flops(p: &[(Tensor, Tensor, Tensor)]) -> f64 {
    p.iter().map(|(a, b, _)| 2.0 * a.numel() as f64 * *b.size().last().unwrap() as f64).sum()
}

/// One benchmark set-up: the agent and its batch, the step's products, the bound's product.
struct Bench {
    agent: Pvo,
    t: TransitionBatch,
    pairs: SegmentPairBatch,
    prods: Vec<(Tensor, Tensor, Tensor)>,
    bound: (Tensor, Tensor, Tensor),
    flops: f64,
}

fn product((a, b, o): &(Tensor, Tensor, Tensor)) {
    let _ = if a.dim() == 2 { a.mm_out(o, b) } else { a.bmm_out(o, b) };
}

fn time(f: impl FnOnce()) -> f64 {
    let t0 = Instant::now();
    f();
    t0.elapsed().as_secs_f64()
}

const BOUND_REPS: usize = 30;

impl Bench {
    fn new(cfg: &PvoConfig) -> Bench {
        tch::manual_seed(0);
        let (od, ad) = (39i64, 4i64);
        let (b, p, l) = (cfg.batch as i64, cfg.pairs as i64, cfg.segment_len as i64);
        let opts = (Kind::Float, Device::Cpu);
        let t = TransitionBatch { obs: Tensor::randn([b, od], opts), action: Tensor::rand([b, ad], opts) * 2.0 - 1.0, next_obs: Tensor::randn([b, od], opts), reward_hat: Tensor::rand([b], opts), not_done: Tensor::ones([b], opts) };
        let pairs = SegmentPairBatch {
            obs: Tensor::randn([p, 2, l, od], opts),
            action: Tensor::rand([p, 2, l, ad], opts) * 2.0 - 1.0,
            next_obs: Tensor::randn([p, 2, l, od], opts),
            not_done: Tensor::ones([p, 2, l], opts),
            reward_hat: Tensor::rand([p, 2, l], opts),
        };
        let agent = Pvo::new(od as usize, ad as usize, cfg.clone(), Device::Cpu).unwrap();
        // The step's products: target twin Q on the transitions (forward), V on them (forward
        // and backward), the updated V on the pairs' next states and the transitions (forward),
        // the twin Q on the pairs (forward and backward), π on the transitions (both).
        let h = &cfg.hidden;
        let dims = |i: i64, o: i64| [vec![i], h.clone(), vec![o]].concat();
        let (bp, nv) = (p * 2 * l, p * 2 * l + b);
        let prods: Vec<_> = [
            products(&dims(od + ad, 1), b, 2, false),
            products(&dims(od, 1), b, 1, true),
            products(&dims(od, 1), nv, 1, false),
            products(&dims(od + ad, 1), bp, 2, true),
            products(&dims(od, ad), b, 1, true),
        ]
        .into_iter()
        .flatten()
        .collect();
        let flops = flops(&prods);
        // The bound: fp32 matmul throughput, same threads, on 800×256 by 256×256 (the
        // largest shape a step is made of).
        let bound = (Tensor::randn([800, 256], opts), Tensor::randn([256, 256], opts), Tensor::zeros([800, 256], opts));
        let mut bench = Bench { agent, t, pairs, prods, bound, flops };
        for _ in 0..20 {
            bench.step();
            bench.products();
            bench.bound();
        }
        bench
    }

    /// Seconds per step over 10 steps.
    fn step(&mut self) -> f64 {
        let (agent, t, pairs) = (&mut self.agent, &self.t, &self.pairs);
        time(|| (0..10).for_each(|_| drop(agent.step(t, pairs)))) / 10.0
    }

    /// Seconds per set of the step's products over 10 sets.
    fn products(&self) -> f64 {
        time(|| (0..10).for_each(|_| self.prods.iter().for_each(product))) / 10.0
    }

    /// GFLOPS of the bound's product over 30 products.
    fn bound(&self) -> f64 {
        let dt = time(|| (0..BOUND_REPS).for_each(|_| product(&self.bound)));
        2.0 * 800.0 * 256.0 * 256.0 * BOUND_REPS as f64 / dt / 1e9
    }
}

fn serve(mut bench: Bench) {
    use std::io::{BufRead, Write};
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "ready");
    let _ = out.flush();
    for line in std::io::stdin().lock().lines() {
        let Ok(cmd) = line else { return };
        let answer = match cmd.trim() {
            "step" => bench.step(),
            "products" => bench.products(),
            "bound" => bench.bound(),
            "flops" => bench.flops,
            other => {
                eprintln!("bench_pvo serve: unknown command '{other}' (step, products, bound, flops)");
                std::process::exit(2);
            }
        };
        if writeln!(out, "{answer}").and_then(|_| out.flush()).is_err() {
            return;
        }
    }
}

fn main() {
    const USAGE: &str = "usage: bench_pvo [STEPS (300)] [THREADS (2)] | bench_pvo serve [THREADS (2)]\n\
        PVO steps/s against the machine's matmul throughput and the step's products alone";
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!("{USAGE}");
        return;
    }
    let serving = args.get(1).is_some_and(|a| a == "serve");
    let positive = |i: usize, default: usize| match args.get(i).map(|s| s.parse::<usize>()) {
        None => default,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("bench_pvo: unexpected argument {:?} (STEPS and THREADS are positive integers)\n{USAGE}", args[i]);
            std::process::exit(2);
        }
    };
    if args.len() > 3 {
        eprintln!("bench_pvo: too many arguments\n{USAGE}");
        std::process::exit(2);
    }
    let steps = if serving { 0 } else { positive(1, 300) };
    let threads = positive(2, 2) as i32;
    pbrl_learn::configure_cpu(threads, false).expect("cpu configuration");
    let cfg = PvoConfig::default();
    let mut bench = Bench::new(&cfg);
    if serving {
        return serve(bench);
    }
    // Rounds of three chunks, interleaved so that all three see the same machine (a shared
    // machine's speed drifts by ±20 % over seconds): 10 steps, the step's products 10 times,
    // the bound's product 30 times. The median round is the figure for the step and the
    // products, the best round for the bound.
    let (mut step_t, mut prod_t, mut bound_gflops) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..steps.div_ceil(10) {
        step_t.push(bench.step());
        prod_t.push(bench.products());
        bound_gflops.push(bench.bound());
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (step_s, gemm_s) = (median(&mut step_t), median(&mut prod_t));
    let (fast, slow) = (step_t[0], step_t[step_t.len() - 1]);
    let gflops = bound_gflops.iter().copied().fold(0.0, f64::max);
    let flops = bench.flops;
    if std::env::var_os("PER_PRODUCT").is_some() {
        for pr in &bench.prods {
            let dt = time(|| (0..200).for_each(|_| product(pr))) / 200.0;
            let (a, b, _) = pr;
            eprintln!("{:?} @ {:?}: {:.1} us, {:.0} GFLOPS", a.size(), b.size(), dt * 1e6, 2.0 * a.numel() as f64 * *b.size().last().unwrap() as f64 / dt / 1e9);
        }
    }
    let (h, b, p, l) = (&cfg.hidden, cfg.batch, cfg.pairs, cfg.segment_len);
    println!("PVO step (batch {b} + {p} pairs x 2 x {l}, hidden {h:?}, {threads} threads): {:.2} ms = {:.1} steps/s (median of {} chunks of 10; fastest {:.2} ms, slowest {:.2} ms)", step_s * 1e3, 1.0 / step_s, step_t.len(), fast * 1e3, slow * 1e3);
    println!("matmul work per step {:.2} GFLOP in {} products; fp32 matmul throughput {gflops:.0} GFLOPS -> floor {:.2} ms", flops / 1e9, bench.prods.len(), flops / gflops / 1e6);
    let fraction = flops / gflops / step_s / 1e9;
    let gemm_fraction = flops / gflops / gemm_s / 1e9;
    println!("the step's products alone (same shapes, nothing else): {:.2} ms = {:.0} % of the FLOP bound", gemm_s * 1e3, 100.0 * gemm_fraction);
    println!("fraction of the FLOP bound: {:.0} % (the products alone take {:.0} % of the step)", 100.0 * fraction, 100.0 * gemm_s / step_s);
    println!("{{\"steps_per_second\": {}, \"ms_per_step\": {}, \"matmul_gflops\": {gflops}, \"flop_bound_fraction\": {fraction}, \"products_ms\": {}, \"products_flop_bound_fraction\": {gemm_fraction}, \"threads\": {threads}}}", 1.0 / step_s, step_s * 1e3, gemm_s * 1e3);
}
