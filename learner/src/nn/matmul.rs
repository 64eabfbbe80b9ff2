//! The fast engine's matmul in fp32, and what every matmul of it is told:
//! the shapes and transposes ([`Gemm`], one descriptor instead of seven
//! arguments) and the threads ([`Threads`]). Below both [`crate::nn`]
//! (which routes each matmul to fp32 or bf16) and [`crate::nn::bf16`] (whose
//! emulated path runs on [`matmul_f32`]).
use gemm::{gemm, Parallelism};

/// One matmul `C[m, n] (+)= op(A)[m, k] . op(B)[k, n]`, row-major, where
/// `op` transposes when asked (`A` is then stored `[k, m]`, `B` `[n, k]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Gemm {
    pub m: usize,
    pub k: usize,
    pub n: usize,
    /// `A` is stored transposed, `[k, m]`.
    pub a_trans: bool,
    /// `B` is stored transposed, `[n, k]`.
    pub b_trans: bool,
    /// `C += A . B` instead of `C = A . B`.
    pub accumulate: bool,
}

impl Gemm {
    /// `C[m, n] = A[m, k] . B[k, n]`.
    pub fn new(m: usize, k: usize, n: usize) -> Gemm {
        Gemm { m, k, n, a_trans: false, b_trans: false, accumulate: false }
    }
    /// With `A` stored transposed.
    pub fn a_trans(self) -> Gemm {
        Gemm { a_trans: true, ..self }
    }
    /// With `B` stored transposed.
    pub fn b_trans(self) -> Gemm {
        Gemm { b_trans: true, ..self }
    }
    /// Adding into `C`.
    pub fn accumulate(self) -> Gemm {
        Gemm { accumulate: true, ..self }
    }
}

/// How many threads the matmuls use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Threads {
    /// Everything on the calling thread.
    One,
    /// Each matmul split over this many rayon threads.
    Rayon(usize),
    /// The two critics' work on two rayon threads, each matmul single-threaded
    /// (the faster use of 2 cores at these sizes; see docs/benchmarks.md, the profile).
    TwinCritics,
}

impl Threads {
    /// Runs `a` and `b`, in parallel under [`Threads::TwinCritics`]: on
    /// rayon's threads, each in the caller's floating-point mode (its
    /// `--denormals`, [`crate::fpu`]).
    pub fn join<A: Send, B: Send>(self, a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B + Send) -> (A, B) {
        if self == Threads::TwinCritics {
            let fp = crate::fpu::state();
            rayon::join(
                move || {
                    crate::fpu::restore(fp);
                    a()
                },
                move || {
                    crate::fpu::restore(fp);
                    b()
                },
            )
        } else {
            (a(), b())
        }
    }

    pub(crate) fn par(self) -> Parallelism {
        match self {
            Threads::One | Threads::TwinCritics => Parallelism::None,
            Threads::Rayon(n) => Parallelism::Rayon(n),
        }
    }
}

/// `C (+)= A . B` as `g` describes it, in fp32 on `gemm` with explicit
/// strides: the fast engine's fp32 matmul and the kernel of the emulated
/// bf16 path.
pub fn matmul_f32(c: &mut [f32], a: &[f32], b: &[f32], g: Gemm, threads: Threads) {
    let Gemm { m, k, n, a_trans, b_trans, accumulate } = g;
    // Strides (column stride, row stride) of the logical matrices.
    let (a_cs, a_rs) = if a_trans { (m as isize, 1) } else { (1, k as isize) };
    let (b_cs, b_rs) = if b_trans { (k as isize, 1) } else { (1, n as isize) };
    // SAFETY: the slices hold exactly m*k, k*n and m*n elements (asserted in
    // debug builds, guaranteed by the callers' shapes), the strides address
    // only those elements, and `c` does not alias `a` or `b` (&mut vs &).
    unsafe {
        gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            threads.par(),
        )
    }
}

