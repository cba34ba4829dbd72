//! PVO step throughput at the paper's batch (256 transitions + 16 pairs × 2 × 25 steps,
//! Q/V/π 3×256, obs 39, action 4) against the machine's fp32 matmul throughput measured in
//! the same run.
//!
//!     cargo run --release -p pbrl-learn --example bench_pvo -- [STEPS] [THREADS]
use pbrl_learn::pvo::{Pvo, PvoConfig, SegmentPairBatch, TransitionBatch};
use std::time::Instant;
use tch::{Device, Kind, Tensor};

fn mlp_flops(dims: &[i64]) -> f64 {
    2.0 * dims.windows(2).map(|w| (w[0] * w[1]) as f64).sum::<f64>()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let steps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(300);
    let threads: i32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(2);
    pbrl_learn::configure_cpu(threads);
    tch::manual_seed(0);
    let (od, ad) = (39i64, 4i64);
    let cfg = PvoConfig::default();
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
    let mut agent = Pvo::new(od as usize, ad as usize, cfg.clone(), Device::Cpu).unwrap();
    for _ in 0..20 {
        agent.train_step(&t, &pairs);
    }
    // Timed in chunks of 10 steps; the median chunk is the figure (robust to the other
    // tenants of a shared machine), the spread is printed beside it.
    let mut chunks: Vec<f64> = (0..steps.div_ceil(10))
        .map(|_| {
            let t0 = Instant::now();
            for _ in 0..10 {
                agent.train_step(&t, &pairs);
            }
            t0.elapsed().as_secs_f64() / 10.0
        })
        .collect();
    chunks.sort_by(f64::total_cmp);
    let step_s = chunks[chunks.len() / 2];
    let (fast, slow) = (chunks[0], chunks[chunks.len() - 1]);
    // fp32 matmul throughput, same threads: 800×256 by 256×256, the shapes a step is made of.
    let (x, w) = (Tensor::randn([800, 256], opts), Tensor::randn([256, 256], opts));
    for _ in 0..20 {
        let _ = x.matmul(&w);
    }
    // The bound is the best of 20 chunks of 100 products.
    let gflops = (0..20)
        .map(|_| {
            let t1 = Instant::now();
            for _ in 0..100 {
                let _ = x.matmul(&w);
            }
            2.0 * 800.0 * 256.0 * 256.0 * 100.0 / t1.elapsed().as_secs_f64() / 1e9
        })
        .fold(0.0, f64::max);
    // Matmul work of one step (forward = 2·Σ d_i d_{i+1} per row; backward ≈ 2× forward).
    let h = &cfg.hidden;
    let dims = |i: i64, o: i64| [vec![i], h.clone(), vec![o]].concat();
    let (q, v, pi) = (mlp_flops(&dims(od + ad, 1)), mlp_flops(&dims(od, 1)), mlp_flops(&dims(od, ad)));
    let (bt, bp) = (b as f64, (p * 2 * l) as f64);
    let flops = 2.0 * bt * q + 3.0 * bt * v + bp * v + 2.0 * 3.0 * bp * q + bt * v + 3.0 * bt * pi;
    println!("PVO step (batch {b} + {p} pairs x 2 x {l}, hidden {h:?}, {threads} threads): {:.2} ms = {:.1} steps/s (median of {} chunks of 10; fastest {:.2} ms, slowest {:.2} ms)", step_s * 1e3, 1.0 / step_s, chunks.len(), fast * 1e3, slow * 1e3);
    println!("matmul work per step {:.2} GFLOP; fp32 matmul throughput {gflops:.0} GFLOPS -> floor {:.2} ms", flops / 1e9, flops / gflops / 1e6);
    let fraction = flops / gflops / step_s / 1e9;
    println!("fraction of the FLOP bound: {:.0} %", 100.0 * fraction);
    println!("{{\"steps_per_second\": {}, \"ms_per_step\": {}, \"matmul_gflops\": {gflops}, \"flop_bound_fraction\": {fraction}, \"threads\": {threads}}}", 1.0 / step_s, step_s * 1e3);
}
