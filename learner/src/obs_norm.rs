//! Observation normalisation (`--normalize-obs`), as SB3's `VecNormalize`
//! does it for off-policy learners: running mean and variance of the
//! observations of the transitions inserted into the replay buffer (the
//! buffer keeps raw observations), and every minibatch normalised at
//! sampling with the statistics of that moment, so one update sees one
//! frozen normalisation. The statistics are in the checkpoint and in every
//! policy file (`maxent-policy-v2`, [`maxent_proto::policy::ObsNormalization`]),
//! so the actors, `actor rollout`, the Python loader and the ONNX export act
//! on the input the networks were trained on.
//!
//! Per dimension: `count`, `mean`, `var` (population) over everything seen,
//! merged batch by batch with Chan et al.'s parallel rule (numerically the
//! same as SB3's `RunningMeanStd`, count starting at 1e-4); the policy's f32
//! input is `clamp((obs - mean) / sqrt(var + 1e-8), -clip, clip)`.
use maxent_proto::policy::ObsNormalization;

/// The count the statistics start from (SB3's `epsilon`): the mean starts at
/// 0 and the variance at 1 with this weight.
pub const INITIAL_COUNT: f64 = 1e-4;
/// Added to the variance under the square root.
pub const VAR_EPS: f64 = 1e-8;
/// SB3's `clip_obs` default.
pub const DEFAULT_CLIP: f32 = 10.0;

/// Running statistics of the inserted observations.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ObsNorm {
    pub count: f64,
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub clip: f32,
}

impl ObsNorm {
    /// Statistics of `obs_dim` values, none seen yet.
    pub fn new(obs_dim: usize, clip: f32) -> ObsNorm {
        ObsNorm { count: INITIAL_COUNT, mean: vec![0.0; obs_dim], var: vec![1.0; obs_dim], clip }
    }

    /// Merges the observations `rows` (`[n, obs_dim]`).
    pub fn update(&mut self, rows: &[f32]) {
        let d = self.mean.len();
        if d == 0 || rows.len() < d {
            return;
        }
        let n = (rows.len() / d) as f64;
        for j in 0..d {
            let col = rows.iter().skip(j).step_by(d).map(|&x| f64::from(x));
            let batch_mean = col.clone().sum::<f64>() / n;
            let batch_var = col.map(|x| (x - batch_mean) * (x - batch_mean)).sum::<f64>() / n;
            let delta = batch_mean - self.mean[j];
            let total = self.count + n;
            let m2 = self.var[j] * self.count + batch_var * n + delta * delta * self.count * n / total;
            self.mean[j] += delta * n / total;
            self.var[j] = m2 / total;
        }
        self.count += n;
    }

    /// The f32 normalisation of this moment (what a policy file carries).
    pub fn snapshot(&self) -> ObsNormalization {
        ObsNormalization {
            mean: self.mean.iter().map(|&m| m as f32).collect(),
            std: self.var.iter().map(|&v| (v + VAR_EPS).sqrt() as f32).collect(),
            clip: self.clip,
        }
    }

    /// Checks statistics read from a checkpoint: `obs_dim` finite values,
    /// variances and count non-negative, a positive clip.
    pub fn check(&self, obs_dim: usize) -> Result<(), String> {
        if self.mean.len() != obs_dim || self.var.len() != obs_dim {
            return Err(format!("{} means and {} variances for {obs_dim} observations", self.mean.len(), self.var.len()));
        }
        let ok = self.count.is_finite() && self.count > 0.0 && self.mean.iter().all(|m| m.is_finite()) && self.var.iter().all(|v| v.is_finite() && *v >= 0.0) && self.clip.is_finite() && self.clip > 0.0;
        if !ok {
            return Err("the statistics must be finite, with a positive count and clip and non-negative variances".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_merge_into_the_statistics_of_everything_seen() {
        let rows: Vec<f32> = (0..60).map(|k| ((k * 7919) % 101) as f32 * 0.37 - 11.0).collect();
        let mut one = ObsNorm::new(3, DEFAULT_CLIP);
        one.update(&rows);
        let mut parts = ObsNorm::new(3, DEFAULT_CLIP);
        for chunk in rows.chunks(3 * 4) {
            parts.update(chunk);
        }
        // Two-pass statistics of the 20 rows, with the initial count's weight (mean 0, var 1).
        for j in 0..3 {
            let col: Vec<f64> = rows.iter().skip(j).step_by(3).map(|&x| f64::from(x)).collect();
            let n = col.len() as f64 + INITIAL_COUNT;
            let mean = col.iter().sum::<f64>() / n;
            let var = (col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() + INITIAL_COUNT * (1.0 + mean * mean)) / n;
            for s in [&one, &parts] {
                assert!((s.mean[j] - mean).abs() < 1e-9 * mean.abs().max(1.0), "{} {mean}", s.mean[j]);
                assert!((s.var[j] - var).abs() < 1e-9 * var, "{} {var}", s.var[j]);
            }
        }
        assert!((one.count - (20.0 + INITIAL_COUNT)).abs() < 1e-12);
        let snap = one.snapshot();
        assert_eq!(snap.std[0], (one.var[0] + VAR_EPS).sqrt() as f32);
        assert!(one.check(3).is_ok() && one.check(4).is_err());
        let mut bad = one.clone();
        bad.var[1] = f64::NAN;
        assert!(bad.check(3).is_err());
    }
}
