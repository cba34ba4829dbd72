//! Learning on libtorch through tch.
//!
//! * [`nets`]: the ReLU MLP of every network (`Mlp`) and the twin Q (`TwinMlp`, both
//!   members in one set of tensors); the reward model trains them through autograd, the
//!   PVO / IQL step differentiates them by hand into the optimiser's buffer.
//! * [`policy`]: the Gaussian policy of the AWR agents and its Eq. 7 gradients.
//! * [`adam`]: Adam over one flat parameter (and gradient) buffer, its state checkpointable.
//! * [`agent`]: the agent trait and its batches; [`agents`]: one file per agent (PVO, IQL,
//!   and what they share); [`run`]: the one run loop, generic over the trait (streaming
//!   replay, metrics, checkpoints and `--resume`, evaluation, policy export).
//! * [`dynamics`]: the transition-model ensemble (Gaussian MLPs by maximum likelihood) of
//!   PVO's `--transition-model` (appendix F.1).
//! * [`reward`]: the reward-model ensemble of the paper's Table 7, trained by Bradley-Terry
//!   maximum likelihood with soft labels on a preference set and its store.
//!
//! Only this crate (and the `pbrl` binary) links libtorch; `pbrl-data` builds without it.
#![deny(missing_docs)]

pub mod adam;
pub mod agent;
pub mod agents;
pub mod dynamics;
pub mod losses;
pub mod nets;
pub mod policy;
pub mod preference_transformer;
pub mod relabel;
pub mod reward;
pub mod reward_cache;
pub mod run;
pub mod select;
pub mod sac;
#[cfg(test)]
mod test_util;

use std::path::PathBuf;

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// libtorch failed (shapes, devices, files).
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] pbrl_store::Error),
    /// The preference set failed.
    #[error(transparent)]
    Pairs(#[from] pbrl_pairs::Error),
    /// Inputs that do not fit together.
    #[error("{0}")]
    Invalid(String),
    /// An I/O error on `path`.
    #[error("{}: {source}", path.display())]
    Io {
        /// File involved.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
}

/// Result alias of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Pins libtorch's CPU kernels to their AVX2 versions where the CPU has AVX2 and FMA, unless
/// the user chose otherwise: MKL's matrix products (`MKL_CBWR=AVX2`, its conditional numerical
/// reproducibility) and ATen's own vectorised kernels (`ATEN_CPU_CAPABILITY=avx2`).
///
/// Left to itself MKL runs outside its reproducibility mode, where a product's rounding may
/// depend on the arrays' memory alignment and on the CPU's branch (Zen on an AMD EPYC,
/// AVX-512 on a recent Intel), and ATen takes AVX-512 kernels where it finds them: the same
/// plan trained a reward model of held-out accuracy 0.833 on one machine and 0.819 on another
/// (docs/results/pvo-stability.md). On this 2-core AMD EPYC an unpinned reward model differs
/// in its bits from a pinned one, and `MKL_CBWR=AUTO` (reproducible on the CPU's own branch)
/// equals `AVX2`. Pinned, a run with the same flags and thread count should give the same bits
/// on any x86-64 machine with AVX2, so a grid continued on a fresh machine stays paired with
/// what it holds. Cost measured here: none (reward model 5.93 s vs 5.87 s; PVO 600 steps 33.9
/// vs 33.9 s); on an AVX-512 machine it gives up those kernels. Set either variable yourself
/// to choose otherwise.
///
/// Must run before the first tensor operation: both libraries read their variable once.
pub fn pin_cpu_numerics() {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        for (key, value) in [("MKL_CBWR", "AVX2"), ("ATEN_CPU_CAPABILITY", "avx2")] {
            if std::env::var_os(key).is_none() {
                std::env::set_var(key, value);
            }
        }
    }
}

/// Sets libtorch's intra-op thread count, keeps freed tensor memory mapped in the process,
/// and with `flush_denormals` makes the CPU's arithmetic treat denormal numbers as zero
/// (see [`set_flush_denormals`]).
///
/// A training step allocates and frees dozens of activation and gradient buffers of
/// 0.1–2 MB. glibc serves blocks above its mmap threshold with fresh mappings and hands
/// freed heap tops back to the kernel, so each PVO step page-faulted about 1400 times
/// (`/usr/bin/time -v`: 677k minor faults for 420 steps, against 24k with the thresholds
/// below) and ran 15–20 % slower. Blocks up to 32 MiB now come from the heap and up to
/// 128 MiB of free heap top is kept; peak memory is unchanged (the same blocks are reused
/// every step). No effect outside glibc.
///
/// Call it on the main thread before the first tensor operation: libtorch's pool threads
/// copy the floating-point mode of the thread that starts them.
pub fn configure_cpu(threads: i32, flush_denormals: bool) -> Result<()> {
    if flush_denormals {
        set_flush_denormals(true)?;
    }
    tch::set_num_threads(threads.max(1));
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; it is called before the training
    // threads start and glibc serialises it against concurrent allocation anyway.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 128 << 20);
    }
    Ok(())
}

/// Sets (or with `on == false` clears) the calling thread's SSE control register (MXCSR) bits
/// that flush denormal results to zero (FTZ, bit 15) and read denormal inputs as zero (DAZ,
/// bit 6): what PyTorch's `torch.set_flush_denormal` does. Threads started afterwards by this
/// thread inherit the mode.
///
/// Why: the Adam moments of a dead ReLU unit (its gradient exactly zero) decay by β₁ and β₂
/// every step, through the denormal range (below 1.2e-38 in f32), where a square root takes
/// the CPU's and MKL's slow path. In a 300k-step SAC collection 18 % of the Adam state was
/// denormal at 190k steps and 11.5 % of the samples of `perf` were in MKL's
/// `vssqrt_cout_rare`, while the collection slowed from 41–42 to 28–32 steps/s. Flushed,
/// those moments are exact zeros, whose Adam update is zero, as the denormals' (≈ 1e-31 ×
/// the learning rate) nearly is.
///
/// It changes results in their low bits wherever a denormal would have reached one, so a run
/// with it may differ from one without (a SAC collection continued 5000 steps from its 40k
/// checkpoint wrote the same transitions either way): the commands take it as a flag
/// (`--flush-denormals`), record it, and refuse to `--resume` across it.
///
/// Errors on a CPU other than x86-64.
pub fn set_flush_denormals(on: bool) -> Result<()> {
    #[cfg(target_arch = "x86_64")]
    {
        const FTZ_DAZ: u32 = 0x8040;
        let csr = read_mxcsr();
        let csr = if on { csr | FTZ_DAZ } else { csr & !FTZ_DAZ };
        // SAFETY: ldmxcsr loads the calling thread's MXCSR from a valid pointer to a local
        // u32 that differs from the current value only in the FTZ and DAZ bits (every x86-64
        // CPU has both), not in the rounding mode or the exception masks.
        unsafe { std::arch::asm!("ldmxcsr [{}]", in(reg) &csr as *const u32, options(nostack, readonly, preserves_flags)) };
        Ok(())
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        if on {
            return Err(Error::Invalid("--flush-denormals: only available on x86-64 CPUs".into()));
        }
        Ok(())
    }
}

/// The calling thread's MXCSR.
#[cfg(target_arch = "x86_64")]
fn read_mxcsr() -> u32 {
    let mut csr: u32 = 0;
    // SAFETY: stmxcsr stores MXCSR through a valid pointer to a local u32.
    unsafe { std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr as *mut u32, options(nostack, preserves_flags)) };
    csr
}

/// Whether the calling thread flushes denormals (FTZ and DAZ both set), for tests and reports.
pub fn flushes_denormals() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        read_mxcsr() & 0x8040 == 0x8040
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Loads libtorch's CUDA backend, `libtorch_cuda.so` beside the libtorch this crate was built
/// against (once; later calls return the first outcome).
///
/// The binaries link libtorch_cpu only, so that they start where the CUDA libraries are not
/// installed (they are ≈ 3 GB: `CUDA=1 bash tools/setup.sh`). The backend registers itself
/// with libtorch when loaded, which must happen before libtorch is first asked about CUDA.
pub fn load_cuda_backend() -> Result<()> {
    static LOADED: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
    LOADED
        .get_or_init(|| {
            use std::os::unix::ffi::OsStrExt;
            let path = std::path::Path::new(env!("PBRL_LIBTORCH_LIB")).join("libtorch_cuda.so");
            let c = std::ffi::CString::new(path.as_os_str().as_bytes()).map_err(|e| e.to_string())?;
            // SAFETY: dlopen with a NUL-terminated path; dlerror's message is copied at once.
            unsafe {
                if libc::dlopen(c.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL).is_null() {
                    let e = libc::dlerror();
                    return Err(if e.is_null() { format!("{}: not loadable", path.display()) } else { std::ffi::CStr::from_ptr(e).to_string_lossy().into_owned() });
                }
            }
            Ok(())
        })
        .clone()
        .map_err(|e| Error::Invalid(format!("--device cuda: libtorch's CUDA backend did not load ({e}); `CUDA=1 bash tools/setup.sh` installs the libraries it needs")))
}

/// Parses `cpu`, `cuda` or `cuda:N` (loading the CUDA backend for the latter two).
pub fn parse_device(s: &str) -> Result<tch::Device> {
    if s == "cuda" || s.starts_with("cuda:") {
        load_cuda_backend()?;
    }
    match s {
        "cpu" => Ok(tch::Device::Cpu),
        "cuda" => {
            if tch::Cuda::is_available() {
                Ok(tch::Device::Cuda(0))
            } else {
                Err(Error::Invalid("--device cuda: libtorch sees no CUDA device".into()))
            }
        }
        other => match other.strip_prefix("cuda:").and_then(|n| n.parse().ok()) {
            Some(n) if tch::Cuda::is_available() && (n as i64) < tch::Cuda::device_count() => Ok(tch::Device::Cuda(n)),
            Some(_) => Err(Error::Invalid(format!("--device {other}: no such CUDA device"))),
            None => Err(Error::Invalid(format!("unknown device '{other}' (cpu, cuda, cuda:N)"))),
        },
    }
}
