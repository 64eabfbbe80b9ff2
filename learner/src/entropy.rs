//! The entropy terms of the V-network actor-critics, below both
//! algorithms that use them: Shannon `log pi` (SAC v1,
//! [`crate::fast::sac_v1`]) and Tsallis `log_q pi` (TAC, [`crate::tac`]).
//!
//! `log_q` of a continuous tanh-squashed density has two forms here:
//! - [`LogQForm::Factorised`] (default, as the reference implementation):
//!   `sum_i log_q(pi_i)` with `pi_i = exp(log pi_i)` floored at
//!   [`DENSITY_FLOOR`] before the power and, for `q >= 2`, capped at
//!   [`DENSITY_CAP`]. An approximation: `log_q` is not additive.
//! - [`LogQForm::Joint`]: the exact `log_q(exp(sum_i log pi_i))`, with the
//!   same floor and cap on the joint density.
//!
//! At `q = 1` exactly, `log_q(exp(x))` is evaluated as `x` (the identity it
//! is), with no floor, so TAC with `q = 1` is SAC v1 bit for bit (tested).
use crate::nn::policy::Sample;

/// The entropy term of the V target and the policy loss.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum EntropyTerm {
    /// `log pi(a|s)` (SAC).
    Shannon,
    /// `log_q pi(a|s)` (TAC).
    Tsallis(TsallisTerm),
}

impl EntropyTerm {
    /// The entropic index: 1 for Shannon, q for Tsallis (the `losses/q` metric).
    pub fn q(&self) -> f32 {
        match self {
            EntropyTerm::Shannon => 1.0,
            EntropyTerm::Tsallis(t) => t.q,
        }
    }

    /// The term per sample and its derivative w.r.t. each `log pi_i`.
    pub fn eval(&self, s: &Sample, act_dim: usize, term: &mut Vec<f32>, d_dims: &mut Vec<f32>) {
        match self {
            EntropyTerm::Shannon => {
                term.clear();
                term.extend_from_slice(&s.log_pi);
                d_dims.clear();
                d_dims.resize(s.log_pi_dims.len(), 1.0);
            }
            EntropyTerm::Tsallis(t) => t.eval(&s.log_pi_dims, &s.log_pi, act_dim, term, d_dims),
        }
    }
}

/// Densities are floored here before `p^(q-1)`.
pub const DENSITY_FLOOR: f32 = 1e-6;
/// For `q >= 2`, densities are capped here (`p^(q-1)` grows at least linearly).
pub const DENSITY_CAP: f32 = 1e6;

/// How `log_q pi` of a multivariate action is formed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum LogQForm {
    Factorised,
    Joint,
}

/// The Tsallis entropy term with its current entropic index.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TsallisTerm {
    /// Entropic index q (> 0); 1 is Shannon.
    pub q: f32,
    pub form: LogQForm,
}

impl TsallisTerm {
    /// `log_q(p)` of `p = exp(log_p)` and its derivative w.r.t. `log_p`,
    /// computed in log space without forming `p`: `log_q(p) = (p^(q-1) - 1)/(q-1)
    /// = expm1((q-1) log p)/(q-1)`, exact as q approaches 1 and finite for
    /// any `log_p` the clamp admits (forming `p = exp(log_p)` overflows to
    /// inf for `log_p > ~88.7`). The density is clamped to
    /// [`DENSITY_FLOOR`, `DENSITY_CAP` for q >= 2], i.e. `log_p` to their logs.
    pub fn log_q_of_exp(&self, log_p: f32) -> (f32, f32) {
        let q = self.q;
        if q == 1.0 {
            return (log_p, 1.0);
        }
        let lo = DENSITY_FLOOR.ln();
        let hi = if q >= 2.0 { DENSITY_CAP.ln() } else { f32::INFINITY };
        let clamped = log_p.clamp(lo, hi);
        let e = (q - 1.0) * clamped;
        // d/d(log p) of expm1((q-1) log p)/(q-1) = p^(q-1) inside the clamp, 0 outside.
        let d = if log_p > lo && log_p < hi { e.exp() } else { 0.0 };
        (e.exp_m1() / (q - 1.0), d)
    }

    /// Per sample: the term and d(term)/d(log pi_i).
    pub fn eval(&self, log_pi_dims: &[f32], log_pi: &[f32], act_dim: usize, term: &mut Vec<f32>, d_dims: &mut Vec<f32>) {
        term.clear();
        d_dims.clear();
        match self.form {
            LogQForm::Factorised => {
                for row in log_pi_dims.chunks_exact(act_dim) {
                    let mut sum = 0.0f32;
                    for &lp in row {
                        let (v, d) = self.log_q_of_exp(lp);
                        sum += v;
                        d_dims.push(d);
                    }
                    term.push(sum);
                }
            }
            LogQForm::Joint => {
                for &lp in log_pi {
                    let (v, d) = self.log_q_of_exp(lp);
                    term.push(v);
                    d_dims.extend(std::iter::repeat_n(d, act_dim));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The engine's `log_q` (f32, log space, clamped) against the f64 oracle
    /// of `crate::tsallis` (Lee et al.'s convention), inside the clamp.
    #[test]
    fn log_q_of_exp_matches_the_tsallis_oracle() {
        for q in [0.5f32, 1.0, 1.5, 2.0, 3.0] {
            let t = TsallisTerm { q, form: LogQForm::Factorised };
            for k in 0..=40 {
                let log_p = -13.0 + k as f32 * 0.6; // ln 1e-6 ~ -13.8 .. ln 1e6 ~ 13.8
                let (v, d) = t.log_q_of_exp(log_p);
                let want = crate::tsallis::log_q((log_p as f64).exp(), q as f64);
                assert!((v as f64 - want).abs() <= 1e-4 * want.abs().max(1.0), "q {q} log p {log_p}: {v} vs {want}");
                // d log_q(e^x)/dx = e^{(q-1)x}, by central differences of the oracle.
                let (x, h) = (log_p as f64, 1e-4);
                let num = (crate::tsallis::log_q((x + h).exp(), q as f64) - crate::tsallis::log_q((x - h).exp(), q as f64)) / (2.0 * h);
                assert!((d as f64 - num).abs() <= 1e-3 * num.abs().max(1.0), "q {q} log p {log_p}: d {d} vs {num}");
            }
        }
    }

    #[test]
    fn q_one_is_the_identity() {
        let t = TsallisTerm { q: 1.0, form: LogQForm::Factorised };
        assert_eq!(t.log_q_of_exp(-3.25), (-3.25, 1.0));
    }

    #[test]
    fn log_q_of_exp_matches_the_definition_and_its_derivative() {
        for q in [0.5f32, 1.5, 2.0, 3.0] {
            let t = TsallisTerm { q, form: LogQForm::Joint };
            for lp in [-3.0f32, -0.5, 0.0, 1.2] {
                let (v, d) = t.log_q_of_exp(lp);
                let want = ((lp.exp()).powf(q - 1.0) - 1.0) / (q - 1.0);
                assert!((v - want).abs() < 1e-5 * (1.0 + want.abs()), "q {q} lp {lp}");
                let h = 1e-3;
                let fd = (t.log_q_of_exp(lp + h).0 - t.log_q_of_exp(lp - h).0) / (2.0 * h);
                assert!((fd - d).abs() < 1e-2 * (1.0 + d.abs()), "q {q} lp {lp}: {fd} vs {d}");
            }
        }
    }

    #[test]
    fn log_densities_past_the_f32_exp_range_stay_finite() {
        // Forming p = exp(log_p) overflowed past ~88.7 for every 1 < q < 2;
        // in log space the limit is 88.7 / (q - 1) (and q >= 2 is capped).
        for (q, lps) in [(0.5f32, &[88.0f32, 89.0, 150.0, 1e4][..]), (1.5, &[88.0, 89.0, 95.0, 150.0]), (1.999, &[88.0, 88.6]), (2.0, &[89.0, 1e4]), (3.0, &[89.0, 1e4])] {
            let t = TsallisTerm { q, form: LogQForm::Joint };
            for &lp in lps {
                let (v, d) = t.log_q_of_exp(lp);
                assert!(v.is_finite() && d.is_finite(), "q {q} log_p {lp}: {v} {d}");
            }
        }
        // Near q = 1 the term tends to log p (no cancellation in p^(q-1) - 1).
        let t = TsallisTerm { q: 1.0 + 1e-4, form: LogQForm::Joint };
        let (v, _) = t.log_q_of_exp(-2.0);
        assert!((v - (-2.0)).abs() < 1e-3, "{v}");
    }

    #[test]
    fn floor_stops_the_gradient() {
        let t = TsallisTerm { q: 1.5, form: LogQForm::Factorised };
        let (v, d) = t.log_q_of_exp(-40.0);
        assert_eq!(d, 0.0);
        assert!((v - (DENSITY_FLOOR.powf(0.5) - 1.0) / 0.5).abs() < 1e-6);
    }

    #[test]
    fn factorised_and_joint_differ_off_q_one() {
        let dims = [-1.0f32, -2.0];
        let lp = [-3.0f32];
        let (mut a, mut b, mut d) = (vec![], vec![], vec![]);
        TsallisTerm { q: 1.5, form: LogQForm::Factorised }.eval(&dims, &lp, 2, &mut a, &mut d);
        TsallisTerm { q: 1.5, form: LogQForm::Joint }.eval(&dims, &lp, 2, &mut b, &mut d);
        assert!((a[0] - b[0]).abs() > 1e-3);
        TsallisTerm { q: 1.0, form: LogQForm::Factorised }.eval(&dims, &lp, 2, &mut a, &mut d);
        TsallisTerm { q: 1.0, form: LogQForm::Joint }.eval(&dims, &lp, 2, &mut b, &mut d);
        assert_eq!(a, b);
    }
}
