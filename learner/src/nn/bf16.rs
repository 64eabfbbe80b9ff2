//! bf16 matmuls for the fast engine (`--matmul`): bf16 operands, fp32
//! accumulation, fp32 results. Weights, gradients, Adam and Polyak stay fp32
//! ("master weights"); only the operands of each matmul are rounded to bf16
//! (round to nearest even), as PyTorch's CPU autocast does for `nn.Linear`.
//!
//! Two implementations of the same numerics:
//! - [`Matmul::Amx`]: Intel AMX tiles (`tdpbf16ps`, Sapphire Rapids and
//!   later). Each tile product multiplies 16x32 by 32x16 bf16 into 16x16
//!   fp32. The operands are packed once per matmul (A row-major, B in the
//!   pair-interleaved "VNNI" layout the instruction reads), zero-padded to
//!   whole tiles. Linux hands AMX's tile state to a process only on request
//!   (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`), so availability
//!   is the CPU's CPUID bits, the OS's XCR0 bits, and that request.
//! - [`Matmul::Avx512Bf16`]: the same packed operands multiplied with
//!   AVX-512 BF16's `vdpbf16ps` (each fp32 lane adds the products of one
//!   bf16 pair), 8 rows x 32 columns of C in registers at a time. For CPUs
//!   with AVX512-BF16 but no AMX: AMD Zen 4 and later, Intel Cooper Lake.
//!   Nothing to ask of the kernel (the zmm state is the AVX-512 one).
//! - [`Matmul::Bf16Emulated`]: the operands rounded to bf16 and multiplied
//!   with the fp32 kernels; runs on any CPU. It is the reference the AMX
//!   and AVX-512 BF16 paths are tested against (they differ only in
//!   accumulation order), and lets the bf16 learning test run where there is
//!   neither.
//!
//! Matmuls with a dimension under [`MIN_DIM`] (output layers, a small input
//! layer) stay fp32 in both, so observations reach the first layer unrounded.
//!
//! [`MatmulMode`] is what the user asks for; [`MatmulMode::resolve`] turns it
//! into a [`Matmul`] on this CPU: `bf16` takes AMX, else AVX-512 BF16, else
//! falls back to fp32 with a log line; `amx` without AMX and `avx512-bf16`
//! without AVX512-BF16 are errors (never an illegal instruction).
use std::sync::OnceLock;

use crate::nn::matmul::{matmul_f32, Gemm, Threads};

/// What `--matmul` asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MatmulMode {
    /// fp32 operands and accumulation (the default; what is learned is unchanged).
    #[default]
    F32,
    /// bf16 operands with fp32 accumulation on AMX where the CPU and kernel allow it,
    /// else with AVX-512 BF16 where the CPU has it; otherwise fp32, with a log line.
    Bf16,
    /// AMX bf16, or an error where this CPU or kernel cannot run it.
    Amx,
    /// AVX-512 BF16 dot products (`vdpbf16ps`), or an error where this CPU has none.
    #[value(name = "avx512-bf16")]
    #[serde(rename = "avx512-bf16")]
    Avx512Bf16,
    /// bf16 operands rounded in software, fp32 kernels (any CPU; slow; the reference).
    Bf16Emulated,
}

/// How the fast engine's matmuls run (a resolved [`MatmulMode`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Matmul {
    #[default]
    F32,
    /// AMX tiles; only constructed by [`MatmulMode::resolve`] after [`amx_available`].
    Amx,
    /// AVX-512 BF16; only constructed by [`MatmulMode::resolve`] after [`avx512_bf16_available`].
    Avx512Bf16,
    Bf16Emulated,
}

/// Why a bf16 path cannot run here.
#[derive(Debug, Clone, thiserror::Error, PartialEq, Eq)]
pub enum AmxError {
    #[error("this CPU has no AVX512-BF16 (with AVX-512 F and BW), or this is not x86-64 Linux; use --matmul f32 or bf16")]
    NoAvx512Bf16,
    #[error("this CPU has no AMX-BF16 (CPUID.7.0:EDX bits 22 and 24, with AVX512-BF16); use --matmul f32 or bf16")]
    NoCpuSupport,
    #[error("the operating system does not enable AMX tile state (XCR0 bits 17-18); use --matmul f32 or bf16")]
    NoOsSupport,
    #[error("the kernel refused AMX tile data to this process (arch_prctl ARCH_REQ_XCOMP_PERM: {0}); use --matmul f32 or bf16")]
    PermissionRefused(String),
    #[error("AMX is for x86-64 Linux; use --matmul f32 or bf16")]
    NotX86Linux,
}

impl MatmulMode {
    /// The implementation this mode runs on this machine.
    pub fn resolve(self) -> Result<Matmul, AmxError> {
        Ok(match self {
            MatmulMode::F32 => Matmul::F32,
            MatmulMode::Bf16Emulated => Matmul::Bf16Emulated,
            MatmulMode::Amx => {
                amx_available()?;
                Matmul::Amx
            }
            MatmulMode::Avx512Bf16 => {
                avx512_bf16_available()?;
                Matmul::Avx512Bf16
            }
            MatmulMode::Bf16 => match (amx_available(), avx512_bf16_available()) {
                (Ok(()), _) => Matmul::Amx,
                (Err(_), Ok(())) => Matmul::Avx512Bf16,
                (Err(e), Err(_)) => {
                    tracing::warn!("--matmul bf16: {e}, and no AVX512-BF16; running fp32 matmuls");
                    Matmul::F32
                }
            },
        })
    }
}

/// Whether AMX bf16 tiles may run in this process (checked once; asks the
/// kernel for the tile state on first call).
pub fn amx_available() -> Result<(), AmxError> {
    static AVAILABLE: OnceLock<Result<(), AmxError>> = OnceLock::new();
    AVAILABLE.get_or_init(detect).clone()
}

/// Whether the AVX-512 BF16 path may run on this CPU (AVX-512 F, BW and BF16).
pub fn avx512_bf16_available() -> Result<(), AmxError> {
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    if std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bw")
        && std::arch::is_x86_feature_detected!("avx512bf16")
    {
        return Ok(());
    }
    Err(AmxError::NoAvx512Bf16)
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn detect() -> Result<(), AmxError> {
    use std::arch::x86_64::{__cpuid, __cpuid_count, _xgetbv};
    // CPUID exists on every x86-64 CPU; leaf 7 is read only when the maximum leaf says it exists.
    let (max_leaf, leaf1) = (__cpuid(0).eax, __cpuid(1));
    if max_leaf < 7 {
        return Err(AmxError::NoCpuSupport);
    }
    let leaf7 = __cpuid_count(7, 0);
    let (amx_bf16, amx_tile) = ((leaf7.edx >> 22) & 1 == 1, (leaf7.edx >> 24) & 1 == 1);
    if !(amx_bf16 && amx_tile && std::arch::is_x86_feature_detected!("avx512bf16") && std::arch::is_x86_feature_detected!("avx512bw")) {
        return Err(AmxError::NoCpuSupport);
    }
    // XGETBV needs OSXSAVE (CPUID.1:ECX bit 27).
    if (leaf1.ecx >> 27) & 1 == 0 {
        return Err(AmxError::NoOsSupport);
    }
    // SAFETY: OSXSAVE is set, so XGETBV(0) is defined.
    let xcr0 = unsafe { _xgetbv(0) };
    if xcr0 & (0b11 << 17) != 0b11 << 17 {
        return Err(AmxError::NoOsSupport);
    }
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with this request only changes which XSAVE features
    // the process may use; it reads and writes no memory of ours.
    let r = unsafe { libc::syscall(libc::SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) };
    if r != 0 {
        return Err(AmxError::PermissionRefused(std::io::Error::last_os_error().to_string()));
    }
    Ok(())
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn detect() -> Result<(), AmxError> {
    Err(AmxError::NotX86Linux)
}

/// fp32 -> bf16, round to nearest even (NaN stays a quiet NaN).
#[inline(always)]
pub fn to_bf16(x: f32) -> u16 {
    (round_bits(x.to_bits()) >> 16) as u16
}

/// The fp32 bits of `bits` rounded to the nearest bf16 (low 16 bits zero),
/// branch-free so that loops over it vectorise; a NaN stays a (quiet) NaN
/// instead of rounding into infinity.
#[inline(always)]
fn round_bits(b: u32) -> u32 {
    let rounded = b.wrapping_add(0x7FFF + ((b >> 16) & 1)) & 0xFFFF_0000;
    let quiet_nan = (b | 0x0040_0000) & 0xFFFF_0000;
    if (b & 0x7FFF_FFFF) > 0x7F80_0000 { quiet_nan } else { rounded }
}

/// bf16 -> fp32 (exact).
#[inline(always)]
pub fn from_bf16(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

/// `x` rounded to the nearest bf16, as an fp32.
#[inline(always)]
pub fn round_bf16(x: f32) -> f32 {
    f32::from_bits(round_bits(x.to_bits()))
}

/// Packed operands, reused across calls (one per thread).
#[derive(Default)]
struct Packs {
    a: Vec<u16>,
    b: Vec<u16>,
}

thread_local! {
    static PACKS: std::cell::RefCell<Packs> = std::cell::RefCell::new(Packs::default());
}

/// The fast engine's matmuls with a dimension below this stay fp32 in the
/// bf16 modes (see `nn::matmul`): AMX would pad them to 16-32 and spend its
/// time loading zeros, where fp32 costs almost nothing.
pub const MIN_DIM: usize = 16;

/// Tiles: 16 rows; A tiles and B tiles hold 32 bf16 (64 bytes) per row.
const TM: usize = 16;
const TK: usize = 32;
/// bf16 elements per tile (1 KiB).
const TILE: usize = TM * TK;
/// Each step of the inner loop computes a 32 x 32 block of C with 4 tiles.
const BM: usize = 2 * TM;
const BN: usize = 2 * TM;

fn round_up(x: usize, to: usize) -> usize {
    x.div_ceil(to) * to
}

/// `C[m, n] (+)= A[m, k] . B[k, n]` on AMX tiles, bf16 operands rounded to
/// nearest even, fp32 accumulation. `a` is row-major `[m][k]` (or `[k][m]`
/// when `a_trans`), `b` row-major `[k][n]` (or `[n][k]` when `b_trans`), `c`
/// row-major `[m][n]`.
///
/// The packs are tile-contiguous (each 16 x 32 bf16 tile is 1 KiB in a row):
/// A tile (mb, kb) holds rows `16 mb..` and columns `32 kb..`; B tile (nb, kb)
/// holds k rows `32 kb..` as 16 pairs, columns `16 nb..`, in the VNNI order
/// `tdpbf16ps` reads (pair j, column x, half h at `j * 32 + x * 2 + h`). Both
/// are zero-padded to whole 32 x 32 blocks.
///
/// # Panics
/// If AMX is not available (callers hold a [`Matmul::Amx`], which
/// [`MatmulMode::resolve`] only returns after [`amx_available`]).
pub fn matmul_amx(c: &mut [f32], a: &[f32], b: &[f32], g: Gemm) {
    assert!(amx_available().is_ok(), "matmul_amx without AMX");
    // SAFETY: AMX is available (asserted), and every CPU with AMX-BF16 has
    // AVX-512 F/BW/BF16 (Sapphire Rapids and later), which the packing uses;
    // `tiles` stores edge blocks through a local block.
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    unsafe {
        packed_matmul(c, a, b, g, tiles)
    }
    #[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
    let _ = (c, a, b, g);
}

/// A kernel on the packs: `(c, a pack, b pack, (m, n), (mp, kp, np), accumulate)`.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
type PackedKernel = unsafe fn(&mut [f32], &[u16], &[u16], (usize, usize), (usize, usize, usize), bool);

/// What both bf16 paths do around their kernel: the shape checks, the
/// empty cases, the operands packed into the padded tiles (see
/// [`matmul_amx`]), then `kernel` on the packs.
///
/// # Safety
/// The CPU runs AVX-512 F/BW/BF16 (the packing) and what `kernel` needs.
/// `kernel` may read the packs' whole padded tiles (all the packing
/// writes) and must write C only at rows < m and columns < n.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
unsafe fn packed_matmul(c: &mut [f32], a: &[f32], b: &[f32], g: Gemm, kernel: PackedKernel) {
    let Gemm { m, k, n, a_trans, b_trans, accumulate } = g;
    assert_eq!(c.len(), m * n, "C is not m x n");
    assert_eq!(a.len(), m * k, "A is not m x k");
    assert_eq!(b.len(), k * n, "B is not k x n");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c.fill(0.0);
        }
        return;
    }
    let (mp, kp, np) = (round_up(m, BM), round_up(k, TK), round_up(n, BN));
    PACKS.with_borrow_mut(|p| {
        // Every element (padding included) is written by the packing.
        p.a.resize(mp * kp, 0);
        p.b.resize(kp * np, 0);
        // SAFETY: the caller's CPU features; the slices' lengths are asserted
        // above, and the packs hold whole padded tiles.
        unsafe {
            if a_trans { pack_a_trans(a, m, k, (mp, kp), &mut p.a) } else { pack_a(a, m, k, (mp, kp), &mut p.a) }
            if b_trans { pack_b_trans(b, k, n, (kp, np), &mut p.b) } else { pack_b(b, k, n, (kp, np), &mut p.b) }
            kernel(c, &p.a, &p.b, (m, n), (mp, kp, np), accumulate)
        }
    });
}

/// `C[m, n] (+)= A[m, k] . B[k, n]` with AVX-512 BF16 (`vdpbf16ps`), bf16
/// operands rounded to nearest even, fp32 accumulation: the operands packed
/// as for AMX (see [`matmul_amx`]), then 8 rows x 32 columns of C at a time
/// in 16 zmm accumulators. Per bf16 pair `j` of a 32-wide k block, row `r`
/// broadcasts its pair `A[r, 2j..2j + 2]` (one u32) and multiplies it with
/// the B tile's pair row `j` (16 columns x 2 halves, one zmm): lane `x`
/// adds `A[r, 2j] B[2j, x] + A[r, 2j + 1] B[2j + 1, x]`.
///
/// # Panics
/// If AVX512-BF16 is not available (callers hold a [`Matmul::Avx512Bf16`],
/// which [`MatmulMode::resolve`] only returns after [`avx512_bf16_available`]).
pub fn matmul_avx512_bf16(c: &mut [f32], a: &[f32], b: &[f32], g: Gemm) {
    assert!(avx512_bf16_available().is_ok(), "matmul_avx512_bf16 without AVX512-BF16");
    // SAFETY: AVX-512 F/BW/BF16 are available (asserted): all the packing and
    // `dots` use; `dots` writes C only at rows < m and columns < n.
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    unsafe {
        packed_matmul(c, a, b, g, dots)
    }
    #[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
    let _ = (c, a, b, g);
}

/// Rows of C per register block of [`dots`] (two blocks per 16-row A tile).
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
const DR: usize = 8;

/// The kernel of [`matmul_avx512_bf16`] on the packs.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn dots(c: &mut [f32], ap: &[u16], bp: &[u16], (m, n): (usize, usize), (mp, kp, np): (usize, usize, usize), accumulate: bool) {
    debug_assert_eq!(ap.len(), mp * kp);
    debug_assert_eq!(bp.len(), kp * np);
    let kbs = kp / TK;
    // The packs as u32 pairs: an A tile row is 16 pairs, a B tile pair row
    // 16 lanes. (Read unaligned: a Vec<u16> is only 2-aligned.)
    let (a32, b32) = (ap.as_ptr() as *const u32, bp.as_ptr() as *const u32);
    const PAIRS: usize = TK / 2;
    for r0 in (0..m).step_by(DR) {
        let (mb, rr0) = (r0 / TM, r0 % TM);
        let rows = (m - r0).min(DR);
        for n0 in (0..n).step_by(BN) {
            let (nb0, nb1) = (n0 / TM, n0 / TM + 1);
            let mut acc = [[_mm512_setzero_ps(); 2]; DR];
            for kb in 0..kbs {
                // SAFETY: tile (x, kb) of a pack holds TILE u16 from
                // ((x * kbs + kb) * TILE); mb < mp / 16 and nb1 < np / 16
                // (m <= mp, n <= np, both padded to 32), and the A tile row
                // rr0 + r < 16 and the B pair row j < 16 lie inside a tile.
                unsafe {
                    let at = a32.add(((mb * kbs + kb) * TILE) / 2 + rr0 * PAIRS);
                    let (bt0, bt1) = (b32.add(((nb0 * kbs + kb) * TILE) / 2), b32.add(((nb1 * kbs + kb) * TILE) / 2));
                    for j in 0..PAIRS {
                        let b0: __m512bh = std::mem::transmute(_mm512_loadu_si512(bt0.add(j * TM) as *const __m512i));
                        let b1: __m512bh = std::mem::transmute(_mm512_loadu_si512(bt1.add(j * TM) as *const __m512i));
                        for (r, acc_r) in acc.iter_mut().enumerate() {
                            let pair: __m512bh = std::mem::transmute(_mm512_set1_epi32(at.add(r * PAIRS + j).read_unaligned() as i32));
                            acc_r[0] = _mm512_dpbf16_ps(acc_r[0], pair, b0);
                            acc_r[1] = _mm512_dpbf16_ps(acc_r[1], pair, b1);
                        }
                    }
                }
            }
            for (r, acc_r) in acc.iter().enumerate().take(rows) {
                for (h, v) in acc_r.iter().enumerate() {
                    let x0 = n0 + h * TM;
                    if x0 >= n {
                        break;
                    }
                    let mask = lanes(n - x0);
                    // SAFETY: row r0 + r < m and the masked columns x0.. < n.
                    unsafe {
                        let dst = c.as_mut_ptr().add((r0 + r) * n + x0);
                        let out = if accumulate { _mm512_add_ps(_mm512_maskz_loadu_ps(mask, dst), *v) } else { *v };
                        _mm512_mask_storeu_ps(dst, mask, out);
                    }
                }
            }
        }
    }
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
use std::arch::x86_64::*;

/// The first `valid` (<= 16) lanes.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[inline(always)]
fn lanes(valid: usize) -> u16 {
    if valid >= 16 { u16::MAX } else { (1u16 << valid) - 1 }
}

/// 32 floats from `p` (the first `valid`, zeros after) as 32 bf16.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn cvt32(p: *const f32, valid: usize) -> __m512i {
    unsafe {
        let lo = _mm512_maskz_loadu_ps(lanes(valid), p);
        let hi = _mm512_maskz_loadu_ps(lanes(valid.saturating_sub(16)), p.wrapping_add(16));
        std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo))
    }
}

/// A row-major `[m][k]`: each row's 32-column chunks straight into the tiles.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn pack_a(a: &[f32], m: usize, k: usize, (mp, kp): (usize, usize), out: &mut [u16]) {
    let kbs = kp / TK;
    for r in 0..mp {
        for kb in 0..kbs {
            let c0 = kb * TK;
            unsafe {
                let v = if r < m { cvt32(a.as_ptr().add(r * k + c0), k - c0) } else { _mm512_setzero_si512() };
                let dst = out.as_mut_ptr().add(((r / TM) * kbs + kb) * TILE + (r % TM) * TK);
                _mm512_storeu_si512(dst as *mut __m512i, v);
            }
        }
    }
}

/// A stored `[k][m]` (A = S^T): per tile, the 32 rows of S (16 columns each)
/// converted two at a time into 16 registers of (row 2p, row 2p + 1) pairs,
/// lane `rr` holding column `rr`, then transposed (16 x 16 u32) so that a
/// register holds one tile row. The same bytes as an element-by-element
/// packing (tested against one).
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn pack_a_trans(a: &[f32], m: usize, k: usize, (mp, kp): (usize, usize), out: &mut [u16]) {
    let kbs = kp / TK;
    for mb in 0..mp / TM {
        let r0 = mb * TM;
        for kb in 0..kbs {
            let c0 = kb * TK;
            let rows = if r0 < m { (k - c0.min(k)).min(TK) } else { 0 };
            let mut regs = [_mm512_setzero_si512(); TM];
            unsafe {
                let valid = lanes(m.saturating_sub(r0));
                for (p, reg) in regs.iter_mut().enumerate().take(rows.div_ceil(2)) {
                    let (q0, q1) = (c0 + 2 * p, c0 + 2 * p + 1);
                    let lo = _mm512_maskz_loadu_ps(valid, a.as_ptr().add(q0 * m + r0));
                    let hi = if 2 * p + 1 < rows { _mm512_maskz_loadu_ps(valid, a.as_ptr().add(q1 * m + r0)) } else { _mm512_setzero_ps() };
                    *reg = pairs(std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo)));
                }
                transpose16(&mut regs);
                let dst = out.as_mut_ptr().add((mb * kbs + kb) * TILE);
                for (rr, reg) in regs.iter().enumerate() {
                    _mm512_storeu_si512(dst.add(rr * TK) as *mut __m512i, *reg);
                }
            }
        }
    }
}

/// Transposes 16 registers of 16 u32 in place (`x[i]` lane `l` becomes
/// `x[l]` lane `i`): four rounds, each swapping bit `s` of the row with bit
/// `s` of the lane (the off-diagonal `b x b` blocks of every `2b x 2b`
/// block, `b = 2^s`), 16 two-source permutes a round.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn transpose16(x: &mut [__m512i; TM]) {
    for (s, (lo, hi)) in TRANSPOSE_IDX.iter().enumerate() {
        let b = 1usize << s;
        // SAFETY: 16 i32 are 64 bytes; AVX-512 F is enabled.
        let (lo, hi) = unsafe { (_mm512_loadu_si512(lo.as_ptr() as *const __m512i), _mm512_loadu_si512(hi.as_ptr() as *const __m512i)) };
        for i in (0..TM).filter(|i| i & b == 0) {
            let (u, v) = (x[i], x[i + b]);
            x[i] = _mm512_permutex2var_epi32(u, lo, v);
            x[i + b] = _mm512_permutex2var_epi32(u, hi, v);
        }
    }
}

/// [`transpose16`]'s permutes, per round `s` (`b = 2^s`): row i (bit s clear)
/// keeps its lanes with bit s clear and takes row i + b's lanes l - b into
/// the others (`lo`, indices 16.. name the second source); row i + b takes
/// row i's lanes l + b into those with bit s clear and keeps the rest (`hi`).
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
const TRANSPOSE_IDX: [([i32; 16], [i32; 16]); 4] = {
    let mut t = [([0i32; 16], [0i32; 16]); 4];
    let mut s = 0;
    while s < 4 {
        let b = 1i32 << s;
        let mut l = 0;
        while l < 16 {
            let set = (l & b) != 0;
            t[s].0[l as usize] = if set { 16 + l - b } else { l };
            t[s].1[l as usize] = if set { 16 + l } else { l + b };
            l += 1;
        }
        s += 1;
    }
    t
};

/// Interleaves two rows of 16 bf16 (in one register: row q in the low half,
/// row q + 1 in the high) into VNNI pairs.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn pairs(v: __m512i) -> __m512i {
    // Lane 2x takes element x (row q), lane 2x + 1 element 16 + x (row q + 1).
    const IDX: [u16; 32] = [0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23, 8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31];
    unsafe { _mm512_permutexvar_epi16(_mm512_loadu_si512(IDX.as_ptr() as *const __m512i), v) }
}

/// B row-major `[k][n]`: rows q and q + 1, 16 columns at a time, interleaved.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn pack_b(b: &[f32], k: usize, n: usize, (kp, np): (usize, usize), out: &mut [u16]) {
    let kbs = kp / TK;
    for q in (0..kp).step_by(2) {
        let (kb, j) = (q / TK, (q % TK) / 2);
        for nb in 0..np / TM {
            let x0 = nb * TM;
            let valid = lanes(n.saturating_sub(x0));
            unsafe {
                let lo = if q < k { _mm512_maskz_loadu_ps(valid, b.as_ptr().wrapping_add(q * n + x0)) } else { _mm512_setzero_ps() };
                let hi = if q + 1 < k { _mm512_maskz_loadu_ps(valid, b.as_ptr().wrapping_add((q + 1) * n + x0)) } else { _mm512_setzero_ps() };
                let v = pairs(std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo)));
                let dst = out.as_mut_ptr().add((nb * kbs + kb) * TILE + j * TK);
                _mm512_storeu_si512(dst as *mut __m512i, v);
            }
        }
    }
}

/// B stored `[n][k]` (B = W^T, W row-major): each (q, q + 1) pair of a
/// column is adjacent in W's row, so a tile is a 16 x 16 transpose of pairs:
/// 16 rows of W converted into 16 registers of pairs, transposed in
/// registers, one tile pair row a register. The same bytes as an
/// element-by-element packing (tested against one).
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn pack_b_trans(b: &[f32], k: usize, n: usize, (kp, np): (usize, usize), out: &mut [u16]) {
    let kbs = kp / TK;
    for nb in 0..np / TM {
        let x0 = nb * TM;
        let cols = n.saturating_sub(x0).min(TM);
        for kb in 0..kbs {
            let c0 = kb * TK;
            let mut regs = [_mm512_setzero_si512(); TM];
            unsafe {
                for (xx, reg) in regs.iter_mut().enumerate().take(cols) {
                    *reg = cvt32(b.as_ptr().add((x0 + xx) * k + c0), k - c0);
                }
                transpose16(&mut regs);
                let dst = out.as_mut_ptr().add((nb * kbs + kb) * TILE);
                for (j, reg) in regs.iter().enumerate() {
                    _mm512_storeu_si512(dst.add(j * TK) as *mut __m512i, *reg);
                }
            }
        }
    }
}

/// The tile configuration: palette 1, tiles 0-7 of 16 rows x 64 bytes.
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[target_feature(enable = "avx512f")]
unsafe fn tiles(c: &mut [f32], ap: &[u16], bp: &[u16], (m, n): (usize, usize), (mp, kp, np): (usize, usize, usize), accumulate: bool) {
    use std::arch::asm;
    debug_assert_eq!(ap.len(), mp * kp);
    debug_assert_eq!(bp.len(), kp * np);
    let mut cfg = TileConfig([0; 64]);
    cfg.0[0] = 1;
    for t in 0..8 {
        cfg.0[16 + 2 * t] = 64; // bytes per row (u16 little-endian)
        cfg.0[48 + t] = 16; // rows
    }
    let mut block = [0f32; BM * BN];
    let kbs = kp / TK;
    let row = TK * 2; // bytes per tile row
    let c_stride = BN * 4;
    unsafe {
        asm!("ldtilecfg [{}]", in(reg) cfg.0.as_ptr(), options(nostack));
        for m0 in (0..mp).step_by(BM) {
            let (a0, a1) = (ap.as_ptr().add((m0 / TM) * kbs * TILE), ap.as_ptr().add((m0 / TM + 1) * kbs * TILE));
            for n0 in (0..np).step_by(BN) {
                let (b0, b1) = (bp.as_ptr().add((n0 / TM) * kbs * TILE), bp.as_ptr().add((n0 / TM + 1) * kbs * TILE));
                // A block inside C is loaded into (accumulate) and stored from the
                // accumulators directly; an edge block goes through `block`.
                let inside = m0 + BM <= m && n0 + BN <= n;
                let cb = c.as_mut_ptr().wrapping_add(m0 * n + n0);
                let cs = n * 4;
                if inside && accumulate {
                    asm!(
                        "tileloadd tmm0, [{c0} + {s}*1]",
                        "tileloadd tmm1, [{c1} + {s}*1]",
                        "tileloadd tmm2, [{c2} + {s}*1]",
                        "tileloadd tmm3, [{c3} + {s}*1]",
                        c0 = in(reg) cb, c1 = in(reg) cb.add(TM), c2 = in(reg) cb.add(TM * n), c3 = in(reg) cb.add(TM * n + TM),
                        s = in(reg) cs,
                        options(nostack, readonly),
                    );
                } else {
                    asm!("tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3", options(nostack, nomem));
                }
                for kb in 0..kbs {
                    let o = kb * TILE;
                    asm!(
                        "tileloadd tmm4, [{a0} + {s}*1]",
                        "tileloadd tmm6, [{b0} + {s}*1]",
                        "tdpbf16ps tmm0, tmm4, tmm6",
                        "tileloadd tmm7, [{b1} + {s}*1]",
                        "tdpbf16ps tmm1, tmm4, tmm7",
                        "tileloadd tmm5, [{a1} + {s}*1]",
                        "tdpbf16ps tmm2, tmm5, tmm6",
                        "tdpbf16ps tmm3, tmm5, tmm7",
                        a0 = in(reg) a0.add(o), a1 = in(reg) a1.add(o), b0 = in(reg) b0.add(o), b1 = in(reg) b1.add(o),
                        s = in(reg) row,
                        options(nostack, readonly),
                    );
                }
                if inside {
                    asm!(
                        "tilestored [{c0} + {s}*1], tmm0",
                        "tilestored [{c1} + {s}*1], tmm1",
                        "tilestored [{c2} + {s}*1], tmm2",
                        "tilestored [{c3} + {s}*1], tmm3",
                        c0 = in(reg) cb, c1 = in(reg) cb.add(TM), c2 = in(reg) cb.add(TM * n), c3 = in(reg) cb.add(TM * n + TM),
                        s = in(reg) cs,
                        options(nostack),
                    );
                    continue;
                }
                let out = block.as_mut_ptr();
                asm!(
                    "tilestored [{c0} + {s}*1], tmm0",
                    "tilestored [{c1} + {s}*1], tmm1",
                    "tilestored [{c2} + {s}*1], tmm2",
                    "tilestored [{c3} + {s}*1], tmm3",
                    c0 = in(reg) out, c1 = in(reg) out.add(TM), c2 = in(reg) out.add(TM * BN), c3 = in(reg) out.add(TM * BN + TM),
                    s = in(reg) c_stride,
                    options(nostack),
                );
                let rows = (m - m0.min(m)).min(BM);
                let cols = (n - n0.min(n)).min(BN);
                for r in 0..rows {
                    let dst = &mut c[(m0 + r) * n + n0..(m0 + r) * n + n0 + cols];
                    let src = &block[r * BN..r * BN + cols];
                    if accumulate {
                        for (d, &s) in dst.iter_mut().zip(src) {
                            *d += s;
                        }
                    } else {
                        dst.copy_from_slice(src);
                    }
                }
            }
        }
        asm!("tilerelease", options(nostack, nomem));
    }
}

/// `C (+)= round_bf16(A) . round_bf16(B)` with the fp32 kernels
/// ([`matmul_f32`]): the AMX path's numerics on any CPU (the same operands,
/// another accumulation order).
pub fn matmul_emulated(c: &mut [f32], a: &[f32], b: &[f32], g: Gemm, threads: Threads) {
    thread_local! {
        static ROUNDED: std::cell::RefCell<(Vec<f32>, Vec<f32>)> = const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
    }
    ROUNDED.with_borrow_mut(|(ar, br)| {
        round_into(a, ar);
        round_into(b, br);
        matmul_f32(c, ar, br, g, threads);
    });
}

/// `dst = round_bf16(src)`.
fn round_into(src: &[f32], dst: &mut Vec<f32>) {
    dst.clear();
    dst.extend(src.iter().map(|&x| round_bf16(x)));
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn bf16_rounding_is_to_nearest_even() {
        assert_eq!(to_bf16(1.0), 0x3F80);
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: ties go to the even (1.0).
        assert_eq!(to_bf16(1.0 + 1.0 / 256.0), 0x3F80);
        // Just above halfway rounds up.
        assert_eq!(to_bf16(f32::from_bits(0x3F80_8001)), 0x3F81);
        // 1 + 3 * 2^-8 is halfway between odd 0x3F81 and even 0x3F82: up.
        assert_eq!(to_bf16(f32::from_bits(0x3F81_8000)), 0x3F82);
        assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
        assert_eq!(from_bf16(to_bf16(f32::INFINITY)), f32::INFINITY);
        assert_eq!(round_bf16(-2.5), -2.5);
        let x = 0.1f32;
        assert!((round_bf16(x) - x).abs() <= x * (1.0 / 256.0));
    }

    #[test]
    fn the_slice_rounding_is_the_scalar_one() {
        let mut xs: Vec<f32> = (0..100_000u32).map(|i| f32::from_bits(i.wrapping_mul(2_654_435_761))).collect();
        xs.extend([0.0, -0.0, 1.0, f32::MAX, f32::MIN_POSITIVE, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 1.0 + 1.0 / 256.0]);
        let mut out = Vec::new();
        round_into(&xs, &mut out);
        for (x, y) in xs.iter().zip(&out) {
            let want = round_bf16(*x);
            assert!(want.to_bits() == y.to_bits() || (want.is_nan() && y.is_nan()), "{x:e}: {y:e} vs {want:e}");
        }
    }

    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    /// The packs, element by element from their layout (see [`matmul_amx`]):
    /// A tile (mb, kb) row rr column cc, B tile (nb, kb) pair j column x half h.
    fn packs_by_element(a: &[f32], b: &[f32], g: Gemm) -> (Vec<u16>, Vec<u16>) {
        let Gemm { m, k, n, a_trans, b_trans, .. } = g;
        let (mp, kp, np) = (round_up(m, BM), round_up(k, TK), round_up(n, BN));
        let kbs = kp / TK;
        let at = |r: usize, c: usize| if r < m && c < k { to_bf16(if a_trans { a[c * m + r] } else { a[r * k + c] }) } else { 0 };
        let bt = |q: usize, x: usize| if q < k && x < n { to_bf16(if b_trans { b[x * k + q] } else { b[q * n + x] }) } else { 0 };
        let mut ap = vec![0u16; mp * kp];
        for (r, c) in (0..mp).flat_map(|r| (0..kp).map(move |c| (r, c))) {
            ap[((r / TM) * kbs + c / TK) * TILE + (r % TM) * TK + c % TK] = at(r, c);
        }
        let mut bp = vec![0u16; kp * np];
        for (q, x) in (0..kp).flat_map(|q| (0..np).map(move |x| (q, x))) {
            bp[((x / TM) * kbs + q / TK) * TILE + ((q % TK) / 2) * TK + (x % TM) * 2 + q % 2] = bt(q, x);
        }
        (ap, bp)
    }

    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    #[test]
    fn the_vector_packings_write_the_layout_bit_for_bit() {
        if let Err(e) = avx512_bf16_available() {
            eprintln!("{e}: the packings are checked where the CPU has AVX-512 BF16");
            return;
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let shapes = [(1, 1, 1), (5, 14, 3), (16, 32, 16), (17, 33, 31), (31, 47, 15), (256, 256, 256), (25, 40, 300), (300, 33, 70), (6, 256, 257)];
        for &(m, k, n) in &shapes {
            for (a_trans, b_trans) in [(false, false), (false, true), (true, false), (true, true)] {
                let g = Gemm { m, k, n, a_trans, b_trans, accumulate: false };
                // Values and exact bf16 halfway points (ties to even).
                let value = |rng: &mut rand_chacha::ChaCha8Rng| {
                    let x: f32 = rng.random_range(-2.0..2.0);
                    if rng.random_range(0..8) == 0 { f32::from_bits((x.to_bits() & 0xFFFF_0000) | 0x8000) } else { x }
                };
                let a: Vec<f32> = (0..m * k).map(|_| value(&mut rng)).collect();
                let b: Vec<f32> = (0..k * n).map(|_| value(&mut rng)).collect();
                let (mp, kp, np) = (round_up(m, BM), round_up(k, TK), round_up(n, BN));
                // Start from garbage: every element, padding included, must be written.
                let (mut ap, mut bp) = (vec![0xBEEFu16; mp * kp], vec![0xBEEFu16; kp * np]);
                // SAFETY: AVX-512 BF16 (checked above) implies F and BW on every CPU that has it.
                unsafe {
                    if a_trans { pack_a_trans(&a, m, k, (mp, kp), &mut ap) } else { pack_a(&a, m, k, (mp, kp), &mut ap) }
                    if b_trans { pack_b_trans(&b, k, n, (kp, np), &mut bp) } else { pack_b(&b, k, n, (kp, np), &mut bp) }
                }
                let (want_a, want_b) = packs_by_element(&a, &b, g);
                assert!(ap == want_a, "A pack {m}x{k} (a_trans {a_trans}) differs from its layout");
                assert!(bp == want_b, "B pack {k}x{n} (b_trans {b_trans}) differs from its layout");
            }
        }
    }

    #[test]
    fn forcing_amx_is_an_error_exactly_where_it_is_unavailable() {
        match (MatmulMode::Amx.resolve(), amx_available()) {
            (Ok(Matmul::Amx), Ok(())) => eprintln!("AMX available: --matmul amx resolves to AMX"),
            (Err(e), Err(d)) => {
                assert_eq!(e, d);
                assert!(e.to_string().contains("--matmul f32"), "{e}");
                // bf16 takes AVX-512 BF16 where there is no AMX, else fp32, instead of failing.
                let fallback = if avx512_bf16_available().is_ok() { Matmul::Avx512Bf16 } else { Matmul::F32 };
                assert_eq!(MatmulMode::Bf16.resolve(), Ok(fallback));
                eprintln!("no AMX here ({e}): checked the error and the fallback");
            }
            other => panic!("resolve and detection disagree: {other:?}"),
        }
        assert_eq!(MatmulMode::F32.resolve(), Ok(Matmul::F32));
        assert_eq!(MatmulMode::Bf16Emulated.resolve(), Ok(Matmul::Bf16Emulated));
    }

    #[test]
    fn forcing_avx512_bf16_is_an_error_exactly_where_it_is_unavailable_and_bf16_prefers_amx() {
        match (MatmulMode::Avx512Bf16.resolve(), avx512_bf16_available()) {
            (Ok(Matmul::Avx512Bf16), Ok(())) => eprintln!("AVX512-BF16 available: --matmul avx512-bf16 resolves to it"),
            (Err(e), Err(d)) => {
                assert_eq!(e, d);
                assert!(e.to_string().contains("--matmul f32"), "{e}");
                eprintln!("no AVX512-BF16 here ({e}): checked the error");
            }
            other => panic!("resolve and detection disagree: {other:?}"),
        }
        let want = match (amx_available(), avx512_bf16_available()) {
            (Ok(()), _) => Matmul::Amx,
            (Err(_), Ok(())) => Matmul::Avx512Bf16,
            (Err(_), Err(_)) => Matmul::F32,
        };
        assert_eq!(MatmulMode::Bf16.resolve(), Ok(want));
    }
}
