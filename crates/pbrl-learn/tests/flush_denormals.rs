//! `set_flush_denormals`: libtorch's kernels, on this thread and on the pool threads started
//! after it, treat denormal floats as zero, and clearing it restores IEEE arithmetic here.
//! One test in its own binary: the mode is per thread and libtorch's pool is per process.
use tch::{Kind, Tensor};

fn values(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.view([-1])).unwrap()
}

#[cfg(target_arch = "x86_64")]
#[test]
fn flushed_denormals_read_and_compute_as_zero_on_every_torch_thread() {
    let tiny = 1.0e-39_f32; // denormal: below f32::MIN_POSITIVE
    assert!(tiny > 0.0 && tiny < f32::MIN_POSITIVE);
    // The expectations are computed in f64, outside libtorch.
    let product = (1.0e-20_f64 * 1.0e-20_f64) as f32; // 1e-40, a denormal result
    assert!(product > 0.0 && product < f32::MIN_POSITIVE);

    assert!(!pbrl_learn::flushes_denormals(), "a fresh thread keeps IEEE denormals");
    let x = Tensor::from_slice(&[tiny]);
    assert_eq!(values(&(&x * 1.0)), [tiny]);
    assert_eq!(values(&(Tensor::from_slice(&[1.0e-20_f32]) * 1.0e-20)), [product]);

    pbrl_learn::configure_cpu(2, true).unwrap();
    assert!(pbrl_learn::flushes_denormals());
    // DAZ: a denormal input reads as zero; FTZ: a denormal result is written as zero.
    // (MKL's vector math keeps its own mode: `x.sqrt()` still computes 3.16e-20. What
    // spares Adam the slow square roots is FTZ on `β₂·v`, which makes its moments zeros.)
    assert_eq!(values(&(&x * 1.0)), [0.0]);
    assert_eq!(values(&(Tensor::from_slice(&[1.0e-20_f32]) * 1.0e-20)), [0.0]);
    // Large enough for ATen to split the work over its 2 threads: every chunk is flushed,
    // whichever thread computed it, and the normal values beside them are untouched.
    let n: i64 = 1 << 20;
    let cpu = (Kind::Float, tch::Device::Cpu);
    let big = Tensor::full([n], 1.0e-20, cpu) * 1.0e-20;
    assert_eq!(big.count_nonzero(None).int64_value(&[]), 0);
    let odd = Tensor::arange(n, cpu).remainder(2);
    let mixed = &odd * 1.0e-20 * 1.0e-20 + (1.0 - &odd) * 3.0;
    assert!(values(&mixed).iter().enumerate().all(|(i, &y)| y == if i % 2 == 0 { 3.0 } else { 0.0 }));

    pbrl_learn::set_flush_denormals(false).unwrap();
    assert!(!pbrl_learn::flushes_denormals());
    assert_eq!(values(&(&x * 1.0)), [tiny]);
}
