//! Subnormal floats on the threads that train (`--denormals flush|keep`).
//!
//! x86 CPUs take a slow microcode path for arithmetic on subnormal floats
//! (magnitudes below `f32::MIN_POSITIVE`, ~1.2e-38). Training makes them:
//! Adam's second moments of gradients that have gone quiet, products of small
//! activations and gradients. In the distributed learner (Hopper-v5, SAC v2,
//! 8 actors, this 2-core Xeon) flushing them raised the update rate from
//! 136-152 to 183-189 updates/s, in the same session, alternated.
//!
//! [`Denormals::Flush`] (the default) sets the MXCSR's flush-to-zero (FTZ:
//! subnormal results become 0) and denormals-are-zero (DAZ: subnormal inputs
//! read as 0) bits on the thread that runs the updates, restored when it is
//! done ([`scoped`]); [`crate::nn::Threads::join`] hands the caller's mode to
//! the helper thread, so `--threads 2` flushes on both. TensorFlow does the
//! same on its CPU threads (`port::ScopedFlushDenormal`); PyTorch keeps subnormals unless
//! `torch.set_flush_denormal(True)`. [`Denormals::Keep`] is IEEE 754 gradual
//! underflow. Either is deterministic: a seed gives the same run.
//!
//! Only x86-64 has the bits; on other CPUs both modes keep subnormals.

/// What the training threads do with subnormal floats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Denormals {
    /// Flush to zero (FTZ and DAZ): much faster where subnormals appear.
    #[default]
    Flush,
    /// IEEE 754 gradual underflow (slow on x86 where subnormals appear).
    Keep,
}

/// FTZ (bit 15) and DAZ (bit 6) of the MXCSR.
#[cfg(target_arch = "x86_64")]
const FTZ_DAZ: u32 = (1 << 15) | (1 << 6);

/// The calling thread's floating-point control state (the MXCSR on x86-64).
pub fn state() -> u32 {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr writes 4 bytes to a valid, aligned u32.
        unsafe { std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr as *mut u32, options(nostack, preserves_flags)) };
        csr
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        0
    }
}

/// Sets the calling thread's floating-point control state (from [`state`]).
pub fn restore(csr: u32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: ldmxcsr reads 4 bytes from a valid u32; `csr` came from stmxcsr
    // (or is that with only FTZ/DAZ changed), so no reserved bit is set.
    unsafe {
        std::arch::asm!("ldmxcsr [{}]", in(reg) &csr as *const u32, options(nostack, readonly, preserves_flags))
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = csr;
}

/// Whether the calling thread flushes subnormals (FTZ and DAZ both set).
pub fn flushing() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        state() & FTZ_DAZ == FTZ_DAZ
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Puts the calling thread in `mode`.
pub fn set(mode: Denormals) {
    #[cfg(target_arch = "x86_64")]
    restore(match mode {
        Denormals::Flush => state() | FTZ_DAZ,
        Denormals::Keep => state() & !FTZ_DAZ,
    });
    #[cfg(not(target_arch = "x86_64"))]
    let _ = mode;
}

/// The calling thread's previous mode, put back when dropped.
#[must_use = "the mode is restored when the guard is dropped"]
pub struct Scoped {
    before: u32,
}

impl Drop for Scoped {
    fn drop(&mut self) {
        restore(self.before);
    }
}

/// Puts the calling thread in `mode` until the guard is dropped.
pub fn scoped(mode: Denormals) -> Scoped {
    let before = state();
    set(mode);
    Scoped { before }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::hint::black_box;

    /// The smallest normal f32 halved (a subnormal result), and a subnormal input.
    fn probes() -> (f32, f32) {
        (black_box(f32::MIN_POSITIVE) * black_box(0.5), black_box(f32::from_bits(1000)) * black_box(1.0))
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn flush_zeroes_subnormals_and_keep_does_not() {
        let before = state();
        {
            let _g = scoped(Denormals::Flush);
            assert!(flushing());
            assert_eq!(probes(), (0.0, 0.0), "FTZ zeroes a subnormal result, DAZ a subnormal input");
            {
                let _k = scoped(Denormals::Keep);
                assert!(!flushing());
                let (r, i) = probes();
                assert_eq!(r.to_bits(), (f32::MIN_POSITIVE * 0.5).to_bits());
                assert_eq!(i.to_bits(), 1000);
            }
            assert!(flushing(), "the inner guard restored Flush");
        }
        assert_eq!(state(), before, "the outer guard restored the thread's state");
        // Normal numbers are untouched.
        let _g = scoped(Denormals::Flush);
        assert_eq!(black_box(1.5f32) * black_box(f32::MIN_POSITIVE * 4.0), 1.5 * f32::MIN_POSITIVE * 4.0);
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_twin_critics_helper_thread_takes_the_callers_mode() {
        use crate::nn::Threads;
        for mode in [Denormals::Flush, Denormals::Keep] {
            let _g = scoped(mode);
            let caller = std::thread::current().id();
            // Enough calls that rayon runs some `b`s on another thread.
            let mut elsewhere = 0;
            for _ in 0..200 {
                let ((fa, ta), (fb, tb)) = Threads::TwinCritics.join(
                    || (flushing(), std::thread::current().id()),
                    || {
                        std::thread::sleep(std::time::Duration::from_micros(50));
                        (flushing(), std::thread::current().id())
                    },
                );
                assert_eq!((fa, fb), (mode == Denormals::Flush, mode == Denormals::Flush), "{mode:?}");
                elsewhere += (ta != caller) as u32 + (tb != caller) as u32;
            }
            assert!(elsewhere > 0, "rayon ran the closures on its threads");
            assert_eq!(flushing(), mode == Denormals::Flush);
        }
    }
}
