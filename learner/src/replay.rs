//! The replay buffer: fixed capacity, a ring, f32 struct-of-arrays, uniform
//! sampling from a seeded RNG. Its memory (capacity x transition size) is
//! checked against the machine's available memory up front.
use rand::Rng;

/// Replay buffer errors.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(
        "replay buffer of {capacity} transitions x {bytes_per} bytes = {need_gib:.2} GiB does not fit: \
         {avail_gib:.2} GiB of memory available; lower --buffer-size"
    )]
    TooLarge { capacity: usize, bytes_per: usize, need_gib: f64, avail_gib: f64 },
    #[error("capacity must be at least 1")]
    ZeroCapacity,
    #[error("transition has {what} of length {got}, expected {expected}")]
    Shape { what: &'static str, got: usize, expected: usize },
    #[error("transition holds a non-finite {0}")]
    NotFinite(&'static str),
}

/// One sampled minibatch, row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    pub size: usize,
    /// `[size, obs_dim]`
    pub obs: Vec<f32>,
    /// `[size, act_dim]`, in the policy's [-1, 1] space.
    pub actions: Vec<f32>,
    /// `[size]`
    pub rewards: Vec<f32>,
    /// `[size, obs_dim]`
    pub next_obs: Vec<f32>,
    /// `[size]`, 1.0 where the episode terminated (no bootstrap), else 0.0.
    /// A time-limit truncation is 0.0: it bootstraps.
    pub terminated: Vec<f32>,
}

/// Memory available to this process, in bytes (Linux `MemAvailable`, or the cgroup limit if lower).
pub fn available_memory() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kb: u64 = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?.split_whitespace().nth(1)?.parse().ok()?;
    let mut avail = kb * 1024;
    if let Ok(s) = std::fs::read_to_string("/sys/fs/cgroup/memory.max") {
        if let Ok(limit) = s.trim().parse::<u64>() {
            avail = avail.min(limit);
        }
    }
    Some(avail)
}

/// The ring buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
    /// Next slot to write.
    head: usize,
    len: usize,
    /// Transitions ever inserted.
    inserted: u64,
}

impl ReplayBuffer {
    /// Bytes one transition takes.
    pub fn bytes_per_transition(obs_dim: usize, act_dim: usize) -> usize {
        4 * (2 * obs_dim + act_dim + 2)
    }

    /// A buffer of `capacity` transitions; errors if it cannot fit in memory.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Result<ReplayBuffer, ReplayError> {
        if capacity == 0 {
            return Err(ReplayError::ZeroCapacity);
        }
        let bytes_per = Self::bytes_per_transition(obs_dim, act_dim);
        let need = capacity as u64 * bytes_per as u64;
        if let Some(avail) = available_memory() {
            // Leave room for the networks, the process and the OS.
            if need > avail.saturating_sub(512 << 20) {
                let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
                return Err(ReplayError::TooLarge { capacity, bytes_per, need_gib: gib(need), avail_gib: gib(avail) });
            }
        }
        // Pages are touched as the ring fills; reserve, don't zero everything up front.
        Ok(ReplayBuffer {
            capacity,
            obs_dim,
            act_dim,
            obs: Vec::with_capacity(capacity * obs_dim),
            actions: Vec::with_capacity(capacity * act_dim),
            rewards: Vec::with_capacity(capacity),
            next_obs: Vec::with_capacity(capacity * obs_dim),
            terminated: Vec::with_capacity(capacity),
            head: 0,
            len: 0,
            inserted: 0,
        })
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Transitions ever inserted (including overwritten ones).
    pub fn inserted(&self) -> u64 {
        self.inserted
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Validates one transition: sizes and finiteness.
    pub fn check(&self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32]) -> Result<(), ReplayError> {
        let shape = |what, got: usize, expected| if got != expected { Err(ReplayError::Shape { what, got, expected }) } else { Ok(()) };
        shape("obs", obs.len(), self.obs_dim)?;
        shape("next_obs", next_obs.len(), self.obs_dim)?;
        shape("action", action.len(), self.act_dim)?;
        if !obs.iter().all(|x| x.is_finite()) {
            return Err(ReplayError::NotFinite("obs"));
        }
        if !next_obs.iter().all(|x| x.is_finite()) {
            return Err(ReplayError::NotFinite("next_obs"));
        }
        if !action.iter().all(|x| x.is_finite()) {
            return Err(ReplayError::NotFinite("action"));
        }
        if !reward.is_finite() {
            return Err(ReplayError::NotFinite("reward"));
        }
        Ok(())
    }

    /// Inserts one transition (overwriting the oldest when full). Nothing is
    /// written when it fails validation.
    pub fn push(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], terminated: bool) -> Result<(), ReplayError> {
        self.check(obs, action, reward, next_obs)?;
        let t = if terminated { 1.0 } else { 0.0 };
        if self.rewards.len() < self.capacity {
            self.obs.extend_from_slice(obs);
            self.actions.extend_from_slice(action);
            self.rewards.push(reward);
            self.next_obs.extend_from_slice(next_obs);
            self.terminated.push(t);
        } else {
            let h = self.head;
            let (o, a) = (self.obs_dim, self.act_dim);
            self.obs[h * o..(h + 1) * o].copy_from_slice(obs);
            self.actions[h * a..(h + 1) * a].copy_from_slice(action);
            self.rewards[h] = reward;
            self.next_obs[h * o..(h + 1) * o].copy_from_slice(next_obs);
            self.terminated[h] = t;
        }
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        self.inserted += 1;
        Ok(())
    }

    /// Samples `size` transitions uniformly with replacement into `out`.
    pub fn sample_into(&self, size: usize, rng: &mut impl Rng, out: &mut Batch) {
        assert!(self.len > 0, "sampling an empty replay buffer");
        let (o, a) = (self.obs_dim, self.act_dim);
        out.size = size;
        for v in [&mut out.obs, &mut out.actions, &mut out.rewards, &mut out.next_obs, &mut out.terminated] {
            v.clear();
        }
        for _ in 0..size {
            let i = rng.random_range(0..self.len);
            out.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            out.actions.extend_from_slice(&self.actions[i * a..(i + 1) * a]);
            out.rewards.push(self.rewards[i]);
            out.next_obs.extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            out.terminated.push(self.terminated[i]);
        }
    }

    /// The raw arrays in ring order (for checkpoints): obs, actions, rewards, next_obs, terminated.
    pub fn arrays(&self) -> [&[f32]; 5] {
        [&self.obs, &self.actions, &self.rewards, &self.next_obs, &self.terminated]
    }

    /// Ring position and counters (for checkpoints).
    pub fn position(&self) -> (usize, usize, u64) {
        (self.head, self.len, self.inserted)
    }

    /// Restores a buffer from [`ReplayBuffer::arrays`] and [`ReplayBuffer::position`].
    pub fn restore(&mut self, arrays: [Vec<f32>; 5], head: usize, len: usize, inserted: u64) -> Result<(), ReplayError> {
        let [obs, actions, rewards, next_obs, terminated] = arrays;
        let n = rewards.len();
        let bad = |what, got, expected| ReplayError::Shape { what, got, expected };
        if n > self.capacity || len != n || head >= self.capacity.max(1) {
            return Err(bad("rewards", n, len));
        }
        // A partly full ring has written slots 0..len in order: its head is len.
        if len < self.capacity && head != len {
            return Err(bad("head", head, len));
        }
        if obs.len() != n * self.obs_dim || next_obs.len() != n * self.obs_dim {
            return Err(bad("obs", obs.len(), n * self.obs_dim));
        }
        if actions.len() != n * self.act_dim || terminated.len() != n {
            return Err(bad("action", actions.len(), n * self.act_dim));
        }
        (self.obs, self.actions, self.rewards, self.next_obs, self.terminated) = (obs, actions, rewards, next_obs, terminated);
        (self.head, self.len, self.inserted) = (head, len, inserted);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn restore_refuses_a_head_that_breaks_fifo_order() {
        let mut b = ReplayBuffer::new(4, 1, 1).unwrap();
        let arrays = || [vec![0.0; 2], vec![0.0; 2], vec![0.0; 2], vec![0.0; 2], vec![0.0; 2]];
        assert!(b.restore(arrays(), 0, 2, 2).is_err(), "partly full: the head must be len");
        assert!(b.restore(arrays(), 2, 2, 2).is_ok());
        let full = || [vec![0.0; 4], vec![0.0; 4], vec![0.0; 4], vec![0.0; 4], vec![0.0; 4]];
        assert!(b.restore(full(), 3, 4, 9).is_ok(), "full: any head");
    }

    #[test]
    fn ring_overwrites_the_oldest() {
        let mut b = ReplayBuffer::new(3, 1, 1).unwrap();
        for i in 0..5 {
            b.push(&[i as f32], &[0.0], i as f32, &[0.0], i == 4).unwrap();
        }
        assert_eq!(b.len(), 3);
        assert_eq!(b.inserted(), 5);
        let mut seen: Vec<f32> = b.arrays()[2].to_vec();
        seen.sort_by(f32::total_cmp);
        assert_eq!(seen, vec![2.0, 3.0, 4.0]);
    }

    #[test]
    fn bad_transitions_are_rejected_and_not_stored() {
        let mut b = ReplayBuffer::new(4, 2, 1).unwrap();
        assert!(matches!(b.push(&[0.0], &[0.0], 0.0, &[0.0, 0.0], false), Err(ReplayError::Shape { .. })));
        assert!(matches!(b.push(&[0.0, f32::NAN], &[0.0], 0.0, &[0.0, 0.0], false), Err(ReplayError::NotFinite("obs"))));
        assert!(matches!(b.push(&[0.0, 0.0], &[0.0], f32::INFINITY, &[0.0, 0.0], false), Err(ReplayError::NotFinite("reward"))));
        assert!(b.is_empty());
    }

    #[test]
    fn too_large_is_a_clear_error() {
        // Humanoid at 1e9 transitions (~2.9 TB) cannot fit on any test machine.
        let e = ReplayBuffer::new(1_000_000_000, 348, 17).unwrap_err();
        assert!(matches!(e, ReplayError::TooLarge { .. }));
        assert!(e.to_string().contains("--buffer-size"), "{e}");
        assert_eq!(ReplayBuffer::bytes_per_transition(348, 17), 2860);
    }

    #[test]
    fn sampling_is_seeded_and_uniform_over_the_contents() {
        let mut b = ReplayBuffer::new(10, 1, 1).unwrap();
        for i in 0..10 {
            b.push(&[i as f32], &[0.0], i as f32, &[0.0], false).unwrap();
        }
        let (mut x, mut y) = (Batch::default(), Batch::default());
        b.sample_into(1000, &mut rand_chacha::ChaCha8Rng::seed_from_u64(5), &mut x);
        b.sample_into(1000, &mut rand_chacha::ChaCha8Rng::seed_from_u64(5), &mut y);
        assert_eq!(x, y);
        let mut counts = [0; 10];
        for r in &x.rewards {
            counts[*r as usize] += 1;
        }
        assert!(counts.iter().all(|&c| c > 60 && c < 140), "{counts:?}");
    }
}
