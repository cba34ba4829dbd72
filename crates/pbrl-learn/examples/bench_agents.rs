//! Steps per second of every agent at the paper's batch (256 transitions, and 16 pairs ×
//! 2 × 25 steps where the agent uses pairs; IPL: 16 labelled pairs × 2 × 15 steps and no
//! transitions, as its authors' Meta-World config; networks 3×256, obs 39, action 4), measured
//! round-robin in chunks of 10 steps so that every agent sees the same machine, each
//! reported beside PVO's as a ratio within the same rounds (medians over rounds).
//!
//!     cargo run --release -p pbrl-learn --example bench_agents -- [ROUNDS] [THREADS] [--json]
use pbrl_learn::agent::{Agent, LabelledPairBatch, SegmentPairBatch, TransitionBatch};
use pbrl_learn::agents::{appo, dppo, ipl, iql, pvo, td3bc, xql};
use std::time::Instant;
use tch::{Device, Kind, Tensor};

const CHUNK: usize = 10;

/// One agent's training step on its own handles to the batches.
type StepFn = Box<dyn FnMut()>;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    const USAGE: &str = "usage: bench_agents [ROUNDS (20)] [THREADS (2)] [--json]\n\
        steps/s of every agent at the paper's batch, each as a ratio to PVO in the same rounds";
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!("{USAGE}");
        return;
    }
    let json = args.iter().any(|a| a == "--json");
    let mut nums = Vec::new();
    for a in args.iter().filter(|a| *a != "--json") {
        match a.parse::<usize>() {
            Ok(n) if n > 0 && nums.len() < 2 => nums.push(n),
            _ => {
                eprintln!("bench_agents: unexpected argument {a:?} (ROUNDS and THREADS are positive integers)\n{USAGE}");
                std::process::exit(2);
            }
        }
    }
    let rounds = nums.first().copied().unwrap_or(20);
    let threads = nums.get(1).map_or(2, |&n| n as i32);
    pbrl_learn::configure_cpu(threads, false).expect("cpu configuration");
    tch::manual_seed(0);
    let (od, ad, b, p, l) = (39i64, 4i64, 256i64, 16i64, 25i64);
    let o = (Kind::Float, Device::Cpu);
    let t = TransitionBatch { obs: Tensor::randn([b, od], o), action: Tensor::rand([b, ad], o) * 2.0 - 1.0, next_obs: Tensor::randn([b, od], o), reward_hat: Tensor::rand([b], o), not_done: Tensor::ones([b], o) };
    let pairs = SegmentPairBatch { obs: Tensor::randn([p, 2, l, od], o), action: Tensor::rand([p, 2, l, ad], o) * 2.0 - 1.0, next_obs: Tensor::randn([p, 2, l, od], o), not_done: Tensor::ones([p, 2, l], o), reward_hat: Tensor::rand([p, 2, l], o) };
    let ls = 15i64;
    let labelled = LabelledPairBatch {
        pairs: SegmentPairBatch { obs: Tensor::randn([p, 2, ls, od], o), action: Tensor::rand([p, 2, ls, ad], o) * 2.0 - 1.0, next_obs: Tensor::randn([p, 2, ls, od], o), not_done: Tensor::ones([p, 2, ls], o), reward_hat: Tensor::zeros([p, 2, ls], o) },
        label: Tensor::rand([p], o).round(),
    };
    let (odu, adu) = (od as usize, ad as usize);
    let va = |pairs: usize| (pairs, 25u32);
    let mut agents: Vec<(&str, StepFn)> = Vec::new();
    macro_rules! add {
        ($name:expr, $agent:expr) => {{
            let mut a = $agent;
            let (t, p) = (t.shallow_clone_batch(), pairs.shallow_clone_batch());
            let l = LabelledPairBatch { pairs: labelled.pairs.shallow_clone_batch(), label: labelled.label.shallow_clone() };
            agents.push(($name, Box::new(move || {
                let _ = a.train_step(&t, &p, &l);
            })));
        }};
    }
    add!("pvo", pvo::Pvo::new(odu, adu, pvo::PvoConfig::default(), Device::Cpu).unwrap());
    add!("iql", iql::Iql::new(odu, adu, iql::IqlConfig::default(), Device::Cpu).unwrap());
    add!("ipl", ipl::Ipl::new(odu, adu, ipl::IplConfig::default(), Device::Cpu).unwrap());
    add!("xql", xql::Xql::new(odu, adu, xql::XqlConfig::default(), Device::Cpu).unwrap());
    let (pn, sl) = va(16);
    add!("xql+va", xql::Xql::new(odu, adu, xql::XqlConfig { va: true, pairs: pn, segment_len: sl, ..Default::default() }, Device::Cpu).unwrap());
    add!("td3bc", td3bc::Td3Bc::new(odu, adu, td3bc::Td3BcConfig::default(), Device::Cpu).unwrap());
    add!("td3bc+va", td3bc::Td3Bc::new(odu, adu, td3bc::Td3BcConfig { va: true, pairs: pn, segment_len: sl, ..Default::default() }, Device::Cpu).unwrap());
    add!("appo", appo::Appo::new(odu, adu, appo::AppoConfig::appo(), Device::Cpu).unwrap());
    add!("pac", appo::Appo::new(odu, adu, appo::AppoConfig { alignment: appo::Alignment::Squared, ..appo::AppoConfig::appo() }, Device::Cpu).unwrap());
    {
        // DPPO ranks its authors' 256 windows per batch: 128 pairs of 25-step segments
        let dp = 128i64;
        let windows = SegmentPairBatch { obs: Tensor::randn([dp, 2, l, od], o), action: Tensor::rand([dp, 2, l, ad], o) * 2.0 - 1.0, next_obs: Tensor::randn([dp, 2, l, od], o), not_done: Tensor::ones([dp, 2, l], o), reward_hat: Tensor::rand([dp, 2, l], o) };
        let mut a = dppo::Dppo::new(odu, adu, dppo::DppoConfig::default(), Device::Cpu).unwrap();
        let t = t.shallow_clone_batch();
        let l = LabelledPairBatch { pairs: labelled.pairs.shallow_clone_batch(), label: labelled.label.shallow_clone() };
        agents.push(("dppo", Box::new(move || {
            let _ = a.train_step(&t, &windows, &l);
        })));
    }
    for (_, step) in agents.iter_mut() {
        for _ in 0..CHUNK {
            step();
        }
    }
    let mut secs: Vec<Vec<f64>> = vec![Vec::new(); agents.len()];
    for r in 0..rounds {
        // alternate the order so that no agent always runs first in a round
        let order: Vec<usize> = if r % 2 == 0 { (0..agents.len()).collect() } else { (0..agents.len()).rev().collect() };
        for i in order {
            let t0 = Instant::now();
            for _ in 0..CHUNK {
                (agents[i].1)();
            }
            secs[i].push(t0.elapsed().as_secs_f64() / CHUNK as f64);
        }
    }
    let rows: Vec<serde_json::Value> = agents
        .iter()
        .enumerate()
        .map(|(i, (name, _))| {
            let ratio = median(secs[0].iter().zip(&secs[i]).map(|(pvo, s)| pvo / s).collect());
            serde_json::json!({ "agent": name, "steps_per_second": 1.0 / median(secs[i].clone()), "speed_vs_pvo": ratio })
        })
        .collect();
    if json {
        println!("{}", serde_json::json!({ "rounds": rounds, "threads": threads, "chunk": CHUNK, "agents": rows }));
    } else {
        println!("{rounds} rounds of {CHUNK} steps, {threads} threads (batch 256 + 16 pairs x 2 x 25 where used, DPPO 256 windows of 25, 3x256, obs 39, action 4)");
        for r in &rows {
            println!("{:>9}  {:7.1} steps/s  {:5.2} x PVO", r["agent"].as_str().unwrap(), r["steps_per_second"].as_f64().unwrap(), r["speed_vs_pvo"].as_f64().unwrap());
        }
    }
}

/// Batches are plain tensors; each agent closure holds its own handles.
trait ShallowCloneBatch {
    fn shallow_clone_batch(&self) -> Self;
}

impl ShallowCloneBatch for TransitionBatch {
    fn shallow_clone_batch(&self) -> Self {
        TransitionBatch { obs: self.obs.shallow_clone(), action: self.action.shallow_clone(), next_obs: self.next_obs.shallow_clone(), reward_hat: self.reward_hat.shallow_clone(), not_done: self.not_done.shallow_clone() }
    }
}

impl ShallowCloneBatch for SegmentPairBatch {
    fn shallow_clone_batch(&self) -> Self {
        SegmentPairBatch { obs: self.obs.shallow_clone(), action: self.action.shallow_clone(), next_obs: self.next_obs.shallow_clone(), not_done: self.not_done.shallow_clone(), reward_hat: self.reward_hat.shallow_clone() }
    }
}
