//! Bit-for-bit copies of the few numpy reductions gymnasium's reward code
//! uses. numpy sums contiguous float arrays pairwise (8 accumulators inside
//! blocks of 128, halves above), so a plain left-to-right sum differs from
//! `np.sum` in the last bits; these match it exactly (tested against numpy by
//! the parity tests).

/// The numbers `np.sum` may add.
pub trait Float: Copy + std::ops::Add<Output = Self> + std::ops::Mul<Output = Self> {
    /// Additive identity.
    const ZERO: Self;
}
impl Float for f32 {
    const ZERO: f32 = 0.0;
}
impl Float for f64 {
    const ZERO: f64 = 0.0;
}

/// `np.sum(a)` for a contiguous 1-D array (numpy's `pairwise_sum`).
pub fn sum<T: Float>(a: &[T]) -> T {
    let n = a.len();
    if n < 8 {
        let mut res = T::ZERO;
        for &x in a {
            res = res + x;
        }
        res
    } else if n <= 128 {
        let mut r = [a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]];
        let mut i = 8;
        while i < n - (n % 8) {
            for j in 0..8 {
                r[j] = r[j] + a[i + j];
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        while i < n {
            res = res + a[i];
            i += 1;
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        sum(&a[..n2]) + sum(&a[n2..])
    }
}

/// `np.sum(np.square(a))`: squares rounded to `T`, then numpy's pairwise sum.
pub fn sum_sq<T: Float>(a: &[T]) -> T {
    // Fixed-size buffer for the common case; no allocation on the hot path.
    if a.len() <= 512 {
        let mut buf = [T::ZERO; 512];
        for (b, &x) in buf.iter_mut().zip(a) {
            *b = x * x;
        }
        sum(&buf[..a.len()])
    } else {
        let sq: Vec<T> = a.iter().map(|&x| x * x).collect();
        sum(&sq)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_sums_are_sequential() {
        assert_eq!(sum(&[1.0f64, 2.0, 3.0]), 6.0);
        assert_eq!(sum::<f64>(&[]), 0.0);
    }

    #[test]
    fn pairwise_order_differs_from_sequential() {
        // 1e16 + 1 + ... : the pairwise order keeps the small terms together.
        let mut a = vec![1.0f64; 16];
        a[0] = 1e16;
        let seq = a.iter().fold(0.0, |s, &x| s + x);
        let pw = sum(&a);
        // r0 = 1e16 + 1 (rounds to 1e16), r1..r7 = 2 each -> 1e16 + 14.
        assert_eq!(pw, 1e16 + 14.0);
        assert_ne!(pw, seq);
    }
}
