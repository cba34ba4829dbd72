//! What a labelling clip costs to read from a long recording: a segment's steps
//! (`read_steps_at`, 25 steps) against the whole episode they lie in (`read_episode_at`, what
//! the clip server read before), in both flavours, measured in the same run.
//!
//!     cargo run --release -p pbrl-store --example bench_segment_read -- [STEPS] [FRAME_KB] [ROUNDS]
//!
//! Writes a store of one episode of STEPS steps (default 20000) whose camera frames are
//! FRAME_KB kilobytes each (default 30, a 640×480 JPEG's size), obs 32 and action 8 wide, into
//! a temporary directory; then, ROUNDS times (default 5), reads the episode whole and reads
//! 25-step segments at 20 places along it. Prints milliseconds per read and the ratio.
use pbrl_store::{Episode, Frames, StoreKind, StoreReader, StoreWriter, StoreWriterOptions};
use std::time::Instant;

fn main() {
    let args: Vec<usize> = std::env::args().skip(1).map(|a| a.parse().expect("STEPS FRAME_KB ROUNDS: whole numbers")).collect();
    let steps = args.first().copied().unwrap_or(20_000);
    let frame_kb = args.get(1).copied().unwrap_or(30);
    let rounds = args.get(2).copied().unwrap_or(5);
    let (od, ad, len) = (32, 8, 25);
    let dir = tempfile::tempdir().expect("a temporary directory");
    let mut ep = Episode::new(0, "bench", od, ad);
    for t in 0..steps {
        let o: Vec<f32> = (0..od).map(|k| (t * od + k) as f32 * 1e-3).collect();
        let n: Vec<f32> = (0..od).map(|k| ((t + 1) * od + k) as f32 * 1e-3).collect();
        ep.push_step(&o, &[0.1; 8], 0.5, &n, false, t + 1 == steps, None);
    }
    // incompressible bytes behind a JPEG signature, as camera frames are
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    ep.frames = Some(
        (0..steps)
            .map(|_| {
                let mut f = vec![0xFF, 0xD8, 0xFF];
                f.extend((0..frame_kb * 1024).map(|_| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    state as u8
                }));
                f
            })
            .collect(),
    );
    for (name, kind) in [("parquet", StoreKind::Parquet), ("mcap", StoreKind::Mcap)] {
        let path = dir.path().join(if kind == StoreKind::Mcap { "s.mcap" } else { "s" });
        let opts = StoreWriterOptions::new(od, ad).with_frames(Some(Frames { encoding: "jpeg".into(), source: "camera".into() }));
        let mut w = StoreWriter::create_kind(&path, kind, opts).expect("create");
        w.write_episode(&ep).expect("write");
        w.finish().expect("finish");
        let r = StoreReader::open(&path).expect("open");
        let (mut whole, mut segment) = (0.0f64, 0.0f64);
        let starts: Vec<usize> = (0..20).map(|i| i * (steps - len) / 19).collect();
        for _ in 0..rounds {
            let t0 = Instant::now();
            std::hint::black_box(r.read_episode_at(0).expect("read"));
            whole += t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            for &s in &starts {
                let seg = r.read_steps_at(0, s, len).expect("read steps");
                assert_eq!(seg.frames.as_ref().map(|f| f.len()), Some(len));
                std::hint::black_box(seg);
            }
            segment += t0.elapsed().as_secs_f64() / starts.len() as f64;
        }
        let (whole, segment) = (whole / rounds as f64 * 1e3, segment / rounds as f64 * 1e3);
        println!("{name:8} episode of {steps} steps, {frame_kb} kB frames: whole {whole:9.1} ms, 25-step segment {segment:7.2} ms, ratio {:7.0}x", whole / segment);
    }
}
