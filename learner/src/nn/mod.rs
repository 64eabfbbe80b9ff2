//! The networks on flat `f32` vectors, below both engines: the MLP and the
//! tanh-Gaussian policy ([`policy`]) whose shapes, parameter layout, init
//! and Adam rule both engines share, and the kernels the fast engine
//! ([`crate::fast`]) and every evaluation run; [`matmul`] (fp32, the
//! [`matmul::Gemm`] descriptor, [`Threads`]) and [`bf16`] (AMX tiles,
//! `--matmul`).
//!
//! Fully connected ReLU networks over flat
//! `f32` parameter vectors, with hand-written forward and backward passes on
//! `gemm` (the same matmul kernels candle uses), fused bias + ReLU, fused
//! ReLU backward, bias gradients folded into one pass, and in-place Adam and
//! Polyak averaging over the whole parameter vector at once.
//!
//! Why not candle's autograd here: one SAC update is ~60 small ops on
//! 256 x 256 matrices, and per-op overhead (allocation, graph bookkeeping,
//! dispatch) dominates at these sizes; measured, stock candle ran at ~0.45x
//! PyTorch. The tensor names and layout are candle's `Linear`
//! (`weight: [out, in]`, `bias: [out]`), so the same parameters load into
//! the candle policy in `maxent_proto::policy` (tested to agree).
pub mod bf16;
pub mod matmul;
pub mod policy;

pub use bf16::Matmul;
pub use matmul::Threads;
use matmul::{matmul_f32, Gemm};

/// Architecture of one MLP: layer widths `[in, h1, ..., out]`, ReLU between,
/// and how its matmuls run (not part of its identity: two MLPs of the same
/// widths are equal whatever their [`Matmul`]).
#[derive(Debug, Clone)]
pub struct Mlp {
    sizes: Vec<usize>,
    /// Offset of each layer's weight in the flat parameter vector (bias follows it).
    offsets: Vec<usize>,
    n_params: usize,
    /// fp32, or bf16 operands (AMX or emulated); see [`crate::nn::bf16`].
    pub matmul: Matmul,
}

impl PartialEq for Mlp {
    fn eq(&self, other: &Mlp) -> bool {
        self.sizes == other.sizes
    }
}
impl Eq for Mlp {}

/// Activations kept by [`Mlp::forward`] for [`Mlp::backward`].
#[derive(Debug, Clone, Default)]
pub struct Cache {
    /// `acts[0]` is the input, `acts[l]` the output of layer `l` (after ReLU
    /// for hidden layers, linear for the last).
    acts: Vec<Vec<f32>>,
    batch: usize,
    /// Scratch gradients, one per layer output.
    grads: Vec<Vec<f32>>,
}

impl Cache {
    /// The network output of the last forward pass, `[batch, out]` row-major.
    pub fn output(&self) -> &[f32] {
        self.acts.last().map(|v| v.as_slice()).unwrap_or(&[])
    }
    /// The batch size of the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }
}

/// `C[m, n] (+)= A[m, k] . B[k, n]` as `g` describes it, by `mm`.
fn matmul(c: &mut [f32], a: &[f32], b: &[f32], g: Gemm, threads: Threads, mm: Matmul) {
    debug_assert_eq!(c.len(), g.m * g.n);
    debug_assert_eq!(a.len(), g.m * g.k);
    debug_assert_eq!(b.len(), g.k * g.n);
    // bf16 only where every dimension fills a tile's 16 rows: the narrow
    // matmuls (an output layer of 1 or 2 x act_dim, an input layer of a few
    // observation dims) are cheap in fp32 and would be mostly padding on AMX.
    if mm == Matmul::F32 || g.m.min(g.k).min(g.n) < crate::nn::bf16::MIN_DIM {
        return matmul_f32(c, a, b, g, threads);
    }
    match mm {
        Matmul::Amx => crate::nn::bf16::matmul_amx(c, a, b, g),
        Matmul::Avx512Bf16 => crate::nn::bf16::matmul_avx512_bf16(c, a, b, g),
        _ => crate::nn::bf16::matmul_emulated(c, a, b, g, threads),
    }
}

impl Mlp {
    /// An MLP with layer widths `sizes` (at least input and output).
    pub fn new(sizes: &[usize]) -> Mlp {
        assert!(sizes.len() >= 2, "an MLP needs an input and an output size");
        let mut offsets = Vec::new();
        let mut n = 0;
        for w in sizes.windows(2) {
            offsets.push(n);
            n += w[0] * w[1] + w[1];
        }
        Mlp { sizes: sizes.to_vec(), offsets, n_params: n, matmul: Matmul::F32 }
    }

    /// Layer widths.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }
    /// Number of layers (linear maps).
    pub fn n_layers(&self) -> usize {
        self.sizes.len() - 1
    }
    /// Length of the flat parameter vector.
    pub fn n_params(&self) -> usize {
        self.n_params
    }
    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }
    /// Output width.
    pub fn output_dim(&self) -> usize {
        *self.sizes.last().expect("sizes is non-empty")
    }

    /// The (weight, bias) ranges of layer `l` in the flat vector.
    pub fn layer_ranges(&self, l: usize) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let (i, o) = (self.sizes[l], self.sizes[l + 1]);
        let w = self.offsets[l];
        (w..w + o * i, w + o * i..w + o * i + o)
    }

    /// PyTorch's default `nn.Linear` init: weight and bias ~ U(-1/sqrt(in), 1/sqrt(in)).
    pub fn init(&self, rng: &mut impl rand::Rng) -> Vec<f32> {
        let mut p = vec![0.0f32; self.n_params];
        for l in 0..self.n_layers() {
            let bound = 1.0 / (self.sizes[l] as f32).sqrt();
            let (w, b) = self.layer_ranges(l);
            for x in &mut p[w] {
                *x = rng.random_range(-bound..bound);
            }
            for x in &mut p[b] {
                *x = rng.random_range(-bound..bound);
            }
        }
        p
    }

    /// Forward pass of a `[batch, in]` input; the output is `cache.output()`.
    pub fn forward(&self, params: &[f32], input: &[f32], batch: usize, cache: &mut Cache, threads: Threads) {
        debug_assert_eq!(params.len(), self.n_params);
        debug_assert_eq!(input.len(), batch * self.input_dim(), "input is not [batch, in]");
        let nl = self.n_layers();
        cache.acts.resize_with(nl + 1, Vec::new);
        cache.batch = batch;
        cache.acts[0].clear();
        cache.acts[0].extend_from_slice(input);
        for l in 0..nl {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let (wr, br) = self.layer_ranges(l);
            let (prev, rest) = cache.acts.split_at_mut(l + 1);
            let x = &prev[l];
            let y = &mut rest[0];
            y.resize(batch * o, 0.0);
            // y = x . W^T (W is [out, in]).
            matmul(y, x, &params[wr], Gemm::new(batch, i, o).b_trans(), threads, self.matmul);
            let bias = &params[br];
            // Branch-free loops so that they vectorise.
            if l + 1 < nl {
                for row in y.chunks_exact_mut(o) {
                    for (v, &b) in row.iter_mut().zip(bias) {
                        *v = (*v + b).max(0.0);
                    }
                }
            } else {
                for row in y.chunks_exact_mut(o) {
                    for (v, &b) in row.iter_mut().zip(bias) {
                        *v += b;
                    }
                }
            }
        }
    }

    /// Backward pass from `d_out = dL/d(output)` (`[batch, out]`).
    /// Adds dL/d(params) into `grads` when given, and writes dL/d(input)
    /// into `d_input` when given; work for what is not asked is skipped.
    pub fn backward(
        &self,
        params: &[f32],
        cache: &mut Cache,
        d_out: &[f32],
        mut grads: Option<&mut [f32]>,
        d_input: Option<&mut Vec<f32>>,
        threads: Threads,
    ) {
        let batch = cache.batch;
        let nl = self.n_layers();
        debug_assert_eq!(d_out.len(), batch * self.output_dim(), "d_out is not [batch, out]");
        cache.grads.resize_with(nl + 1, Vec::new);
        cache.grads[nl].clear();
        cache.grads[nl].extend_from_slice(d_out);
        let want_input = d_input.is_some();
        for l in (0..nl).rev() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let (wr, br) = self.layer_ranges(l);
            let (lower, upper) = cache.grads.split_at_mut(l + 1);
            let dy = &upper[0];
            if let Some(g) = grads.as_deref_mut() {
                // dW[out, in] += dy^T . x ; db[out] += sum over the batch of dy.
                matmul(&mut g[wr.clone()], dy, &cache.acts[l], Gemm::new(o, batch, i).a_trans().accumulate(), threads, self.matmul);
                let db = &mut g[br];
                for row in dy.chunks_exact(o) {
                    for (d, &v) in db.iter_mut().zip(row) {
                        *d += v;
                    }
                }
            }
            if l == 0 && !want_input {
                break;
            }
            // dx[batch, in] = dy . W, then through the ReLU of the layer below (fused).
            let dx = &mut lower[l];
            dx.resize(batch * i, 0.0);
            matmul(dx, dy, &params[wr], Gemm::new(batch, o, i), threads, self.matmul);
            if l > 0 {
                // ReLU backward, branch-free: keep d where the activation is positive.
                for (d, &a) in dx.iter_mut().zip(&cache.acts[l]) {
                    let keep = 0u32.wrapping_sub((a > 0.0) as u32);
                    *d = f32::from_bits(d.to_bits() & keep);
                }
            }
        }
        if let Some(di) = d_input {
            di.clear();
            di.extend_from_slice(&cache.grads[0]);
        }
    }
}

/// Adam's hyperparameters and PyTorch's bias corrections: one definition
/// for both engines' optimisers ([`Adam`] here, `crate::candle::mlp::VarAdam`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamRule {
    /// Learning rate.
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl AdamRule {
    /// PyTorch's defaults except `lr`.
    pub fn pytorch(lr: f32) -> AdamRule {
        AdamRule { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }

    /// At step `t` (from 1): (`lr / (1 - b1^t)`, `sqrt(1 - b2^t)`), so that
    /// `p -= step_size * m / (sqrt(v) / bc2_sqrt + eps)`.
    pub fn corrections(&self, t: u64) -> (f32, f32) {
        let bc1 = 1.0 - self.beta1.powi(t as i32);
        let bc2_sqrt = (1.0 - self.beta2.powi(t as i32)).sqrt();
        (self.lr / bc1, bc2_sqrt)
    }
}

/// Adam (Kingma & Ba 2015) with PyTorch's update rule, in place over a
/// flat parameter vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    pub rule: AdamRule,
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
    /// Steps taken.
    pub t: u64,
}

impl Adam {
    /// Adam for `n` parameters with PyTorch's defaults except `lr`.
    pub fn new(n: usize, lr: f32) -> Adam {
        Adam { rule: AdamRule::pytorch(lr), m: vec![0.0; n], v: vec![0.0; n], t: 0 }
    }

    /// One step: `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) {
        debug_assert_eq!(params.len(), grads.len());
        debug_assert_eq!(params.len(), self.m.len());
        self.t += 1;
        let AdamRule { beta1: b1, beta2: b2, eps, .. } = self.rule;
        let (step_size, bc2_sqrt) = self.rule.corrections(self.t);
        for (((p, &g), m), v) in params.iter_mut().zip(grads).zip(&mut self.m).zip(&mut self.v) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            let denom = v.sqrt() / bc2_sqrt + eps;
            *p -= step_size * *m / denom;
        }
    }
}

/// Polyak averaging in place: `target = tau * online + (1 - tau) * target`.
pub fn polyak(target: &mut [f32], online: &[f32], tau: f32) {
    debug_assert_eq!(target.len(), online.len());
    for (t, &o) in target.iter_mut().zip(online) {
        *t = tau * o + (1.0 - tau) * *t;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Central finite differences in f64 of a scalar loss of the output.
    #[test]
    fn backward_matches_finite_differences() {
        let mlp = Mlp::new(&[5, 7, 6, 3]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let params = mlp.init(&mut rng);
        let batch = 4;
        let x: Vec<f32> = (0..batch * 5).map(|i| ((i * 37 % 11) as f32 - 5.0) / 3.0).collect();
        let w: Vec<f32> = (0..batch * 3).map(|i| ((i * 13 % 7) as f32 - 3.0) / 2.0).collect();
        // loss = sum(w * out)
        let loss = |p: &[f32], x: &[f32]| -> f64 {
            let mut c = Cache::default();
            mlp.forward(p, x, batch, &mut c, Threads::One);
            c.output().iter().zip(&w).map(|(&o, &wi)| o as f64 * wi as f64).sum()
        };
        let mut c = Cache::default();
        mlp.forward(&params, &x, batch, &mut c, Threads::One);
        let mut g = vec![0.0f32; mlp.n_params()];
        let mut dx = Vec::new();
        mlp.backward(&params, &mut c, &w, Some(&mut g), Some(&mut dx), Threads::One);
        let h = 1e-2f32;
        for k in (0..mlp.n_params()).step_by(7) {
            let (mut a, mut b) = (params.clone(), params.clone());
            a[k] += h;
            b[k] -= h;
            let fd = (loss(&a, &x) - loss(&b, &x)) / (2.0 * h as f64);
            assert!((fd - g[k] as f64).abs() < 2e-3 * (1.0 + fd.abs()), "param {k}: fd {fd} vs {}", g[k]);
        }
        for k in 0..x.len() {
            let (mut a, mut b) = (x.clone(), x.clone());
            a[k] += h;
            b[k] -= h;
            let fd = (loss(&params, &a) - loss(&params, &b)) / (2.0 * h as f64);
            assert!((fd - dx[k] as f64).abs() < 2e-3 * (1.0 + fd.abs()), "input {k}: fd {fd} vs {}", dx[k]);
        }
    }

    /// Sum over k of |a_ik| |b_kj|: the scale of the rounding error of C_ij.
    fn abs_product(a: &[f32], b: &[f32], (m, k, n): (usize, usize, usize), i: usize, j: usize, at: bool, bt: bool) -> f32 {
        (0..k).map(|q| (if at { a[q * m + i] } else { a[i * k + q] }).abs() * (if bt { b[j * k + q] } else { b[q * n + j] }).abs()).sum()
    }

    /// The bf16 paths against fp32 and each other, every transpose and odd
    /// shapes (edges of the 16 x 32 tiles): AMX, AVX-512 BF16 and the
    /// emulation differ only in fp32 accumulation order (measured below 1e-6
    /// of sum |a||b|; bound 1e-5); bf16 against fp32 within two bf16
    /// roundings (2^-8 each) of sum |a||b|.
    #[test]
    fn bf16_matmuls_match_their_reference_within_bounds() {
        use crate::nn::bf16::{amx_available, avx512_bf16_available, matmul_amx, matmul_avx512_bf16};
        // The bf16 hardware paths this CPU runs, with their kernels (each is
        // checked where the CPU has it).
        type Kernel = fn(&mut [f32], &[f32], &[f32], Gemm);
        let mut hardware: Vec<(&str, Matmul, Kernel)> = Vec::new();
        for (label, mm, kernel, available) in [
            ("AMX", Matmul::Amx, matmul_amx as Kernel, amx_available()),
            ("AVX-512 BF16", Matmul::Avx512Bf16, matmul_avx512_bf16 as Kernel, avx512_bf16_available()),
        ] {
            match available {
                Ok(()) => hardware.push((label, mm, kernel)),
                Err(e) => eprintln!("{e}: the {label} path is checked where the CPU has it"),
            }
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        // Worst |bf16 - fp32|, then worst |path - emulated| per hardware path.
        let mut worst_bf16 = 0.0f32;
        let mut worst_hw = vec![0.0f32; hardware.len()];
        // (25, 40, 300) and (300, 33, 70): partial blocks after the first
        // ones (a second A tile's half block, a last 32-column block).
        let shapes = [(1, 1, 1), (5, 14, 3), (17, 33, 31), (256, 14, 256), (256, 256, 256), (256, 256, 1), (1, 256, 256), (6, 256, 256), (256, 256, 17), (25, 40, 300), (300, 33, 70)];
        for &(m, k, n) in &shapes {
            for (at, bt) in [(false, false), (false, true), (true, false), (true, true)] {
                for acc in [false, true] {
                    let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
                    let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-2.0..2.0)).collect();
                    let c0: Vec<f32> = (0..m * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                    // The kernels themselves, at every shape (nn::matmul keeps the
                    // narrow ones fp32; checked below).
                    let g = Gemm { m, k, n, a_trans: at, b_trans: bt, accumulate: acc };
                    let f = { let mut c = c0.clone(); matmul_f32(&mut c, &a, &b, g, Threads::One); c };
                    let e = {
                        let mut c = c0.clone();
                        crate::nn::bf16::matmul_emulated(&mut c, &a, &b, g, Threads::One);
                        c
                    };
                    let hw: Vec<Vec<f32>> = hardware.iter().map(|(_, _, kernel)| { let mut c = c0.clone(); kernel(&mut c, &a, &b, g); c }).collect();
                    let routed = |mm: Matmul| { let mut c = c0.clone(); matmul(&mut c, &a, &b, g, Threads::One, mm); c };
                    let narrow = m.min(k).min(n) < crate::nn::bf16::MIN_DIM;
                    let r = routed(Matmul::Bf16Emulated);
                    assert!(r == if narrow { f.clone() } else { e.clone() }, "{m}x{k}x{n}: bf16 routing (narrow: {narrow})");
                    for ((label, mm, _), x) in hardware.iter().zip(&hw) {
                        let rx = routed(*mm);
                        assert!(rx == if narrow { f.clone() } else { x.clone() }, "{m}x{k}x{n}: {label} routing (narrow: {narrow})");
                    }
                    for i in 0..m {
                        for j in 0..n {
                            let scale = abs_product(&a, &b, (m, k, n), i, j, at, bt) + 1e-30;
                            let idx = i * n + j;
                            let d_bf = (e[idx] - f[idx]).abs() / scale;
                            assert!(d_bf <= 2.0 / 256.0, "{m}x{k}x{n} at={at} bt={bt}: emulated {} vs fp32 {}", e[idx], f[idx]);
                            worst_bf16 = worst_bf16.max(d_bf);
                            for (((label, _, _), x), w) in hardware.iter().zip(&hw).zip(&mut worst_hw) {
                                let d = (x[idx] - e[idx]).abs() / scale;
                                assert!(d <= 1e-5, "{m}x{k}x{n} at={at} bt={bt} ({i},{j}): {label} {} vs emulated {}", x[idx], e[idx]);
                                *w = w.max(d);
                            }
                        }
                    }
                }
            }
        }
        eprintln!("worst |bf16 - fp32| / sum|a||b| = {worst_bf16:.2e}");
        for ((label, _, _), w) in hardware.iter().zip(&worst_hw) {
            eprintln!("worst |{label} - emulated| / sum|a||b| = {w:.2e}");
        }
    }

    #[test]
    fn threads_do_not_change_results_much() {
        let mlp = Mlp::new(&[14, 256, 256, 1]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let p = mlp.init(&mut rng);
        let x: Vec<f32> = (0..256 * 14).map(|i| (i % 17) as f32 / 17.0).collect();
        let (mut a, mut b) = (Cache::default(), Cache::default());
        mlp.forward(&p, &x, 256, &mut a, Threads::One);
        mlp.forward(&p, &x, 256, &mut b, Threads::Rayon(2));
        for (u, v) in a.output().iter().zip(b.output()) {
            assert!((u - v).abs() < 1e-4);
        }
    }

    #[test]
    fn adam_first_step_moves_each_parameter_by_lr() {
        let mut adam = Adam::new(3, 0.1);
        let mut p = vec![1.0f32, 1.0, 1.0];
        adam.step(&mut p, &[2.0, -0.5, 0.0]);
        // First step: m_hat = g, v_hat = g^2, so the update is lr * sign(g).
        assert!((p[0] - 0.9).abs() < 1e-6 && (p[1] - 1.1).abs() < 1e-6 && p[2] == 1.0, "{p:?}");
    }

    #[test]
    fn polyak_moves_tau_of_the_way() {
        let mut t = vec![0.0f32, 10.0];
        polyak(&mut t, &[1.0, 0.0], 0.25);
        assert_eq!(t, vec![0.25, 7.5]);
    }
}
