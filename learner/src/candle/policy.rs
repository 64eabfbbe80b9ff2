//! The tanh-Gaussian policy in candle tensors: the same function as
//! `crate::nn::policy` (log-std clamp [-5, 2], `u = mu + sigma eps`,
//! `a = tanh(u)`, `log pi = sum_i [log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i)^2)]`
//! with `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`), with
//! gradients from autograd.
use candle_core::Tensor;

use crate::nn::policy::{LOG_STD_MAX, LOG_STD_MIN};

/// `ln(2 pi) / 2`.
pub const HALF_LOG_2PI: f64 = 0.918_938_533_204_672_7;
const LN_2: f64 = std::f64::consts::LN_2;

/// `softplus(x) = max(x, 0) + ln(1 + e^-|x|)`, stable for large |x|.
pub fn softplus(x: &Tensor) -> candle_core::Result<Tensor> {
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

/// `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`, elementwise: the
/// squash's log-Jacobian.
pub fn tanh_log_det(u: &Tensor) -> candle_core::Result<Tensor> {
    (u.neg()? - softplus(&u.affine(-2.0, 0.0)?)?)?.affine(2.0, 2.0 * LN_2)
}

/// A reparameterised sample from the policy head `[batch, 2 act_dim]` and
/// noise `eps` `[batch, act_dim]`: (`a = tanh(u)` `[batch, act_dim]`,
/// per-dimension `log pi_i` `[batch, act_dim]`).
pub fn sample(head: &Tensor, eps: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
    let ad = eps.dim(1)?;
    debug_assert_eq!(head.dims(), &[eps.dim(0)?, 2 * ad], "policy head and noise shapes");
    let mu = head.narrow(1, 0, ad)?;
    let log_std = head.narrow(1, ad, ad)?.clamp(LOG_STD_MIN, LOG_STD_MAX)?;
    let u = (mu + (log_std.exp()? * eps)?)?;
    let a = u.tanh()?;
    let log_normal = ((eps.sqr()? * -0.5)? - &log_std)?.affine(1.0, -HALF_LOG_2PI)?;
    Ok((a, (log_normal - tanh_log_det(&u)?)?))
}
