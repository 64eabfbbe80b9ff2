//! n-step returns: an adder between the env streams and the replay buffer
//! (Acme's `NStepTransitionAdder`, Ape-X's and R2D2's n-step targets).
//!
//! Each stream (an env of an actor, or `learner train`'s one env) keeps its
//! last `n` steps. When the window is full its oldest step leaves as one
//! transition
//!
//! ```text
//! (s_t, a_t, R_t = sum_{i<m} gamma^i r_{t+i}, s_{t+m}, terminated_{t+m-1}, discount = gamma^m)
//! ```
//!
//! with `m = n`; when the episode ends inside the window (terminated, a
//! time-limit truncation, or a gap in the stream: lost batches, an unstable
//! step), every step still in it leaves with the `m` it has, so no window
//! spans two episodes: a truncated or cut window bootstraps from its last
//! real next state, a terminated one does not. The critics' target becomes
//! `y = R_t + discount (1 - terminated) V(s_{t+m})` (each engine's
//! `next_q_value`).
//!
//! The off-policy bias, as Acme and Ape-X state it: `R_t` sums the rewards
//! of the actions the behaviour policy took at `t+1 .. t+m-1`, not of the
//! current policy's, and no importance correction is made (Retrace and the
//! like would). With small `n` (3 to 5, the usual values) the faster reward
//! propagation tends to outweigh it; `n = 1` is SAC's own target and the
//! default, and it does not go through this adder at all.
use std::collections::{HashMap, VecDeque};

/// One env step as it arrived.
#[derive(Debug, Clone, PartialEq)]
struct Step {
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: f32,
    next_obs: Vec<f32>,
    terminated: bool,
}

/// One n-step transition, ready for the replay buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct NStepTransition {
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    /// `sum_{i<m} gamma^i r_{t+i}`.
    pub reward: f32,
    /// `s_{t+m}`.
    pub next_obs: Vec<f32>,
    /// The window's last step terminated (no bootstrap).
    pub terminated: bool,
    /// `gamma^m`: what the bootstrapped value is discounted by.
    pub discount: f32,
}

/// At most this many streams keep a window; beyond, the least recently
/// active is flushed (as a gap: it bootstraps) to make room.
pub const MAX_STREAMS: usize = 1 << 16;

/// The n-step adder (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct NStep {
    n: usize,
    gamma: f32,
    /// Per stream: its window, the step it expects next, and when it was last active.
    windows: HashMap<u64, (VecDeque<Step>, Option<u32>, u64)>,
    clock: u64,
}

impl NStep {
    /// An adder of `n`-step returns (`n >= 2`) with discount `gamma`.
    pub fn new(n: usize, gamma: f32) -> NStep {
        NStep { n: n.max(1), gamma, windows: HashMap::new(), clock: 0 }
    }

    /// `n`.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The discount factor.
    pub fn gamma(&self) -> f32 {
        self.gamma
    }

    /// Adds one step of `stream` (`step`: its place in the episode, if
    /// known: a step that does not follow the stream's last one ends the
    /// window first) and appends what leaves the window to `out`. A
    /// terminated step ends the window; a truncation is [`NStep::flush`].
    #[allow(clippy::too_many_arguments)]
    pub fn add(&mut self, stream: u64, step: Option<u32>, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], terminated: bool, out: &mut Vec<NStepTransition>) {
        let follows = self.windows.get(&stream).is_none_or(|w| step.is_none() || w.1.is_none() || w.1 == step);
        if !follows || step == Some(0) {
            self.flush(stream, out);
        }
        if !self.windows.contains_key(&stream) && self.windows.len() >= MAX_STREAMS {
            if let Some(oldest) = self.windows.iter().min_by_key(|(_, w)| w.2).map(|(k, _)| *k) {
                self.flush(oldest, out);
            }
        }
        self.clock += 1;
        let clock = self.clock;
        let (n, gamma) = (self.n, self.gamma);
        let w = self.windows.entry(stream).or_insert_with(|| (VecDeque::with_capacity(n), None, clock));
        w.0.push_back(Step { obs: obs.to_vec(), action: action.to_vec(), reward, next_obs: next_obs.to_vec(), terminated });
        w.1 = step.map(|s| s.saturating_add(1));
        w.2 = clock;
        if terminated {
            self.flush(stream, out);
        } else if w.0.len() == self.n {
            let t = emit(gamma, &w.0);
            w.0.pop_front();
            out.push(t);
        }
    }

    /// Ends `stream`'s window (a truncation, a gap, the end of the data):
    /// every step in it leaves with the steps after it that it has.
    pub fn flush(&mut self, stream: u64, out: &mut Vec<NStepTransition>) {
        let Some((mut steps, _, _)) = self.windows.remove(&stream) else { return };
        while !steps.is_empty() {
            out.push(emit(self.gamma, &steps));
            steps.pop_front();
        }
    }

    /// Ends every stream's window.
    pub fn flush_all(&mut self, out: &mut Vec<NStepTransition>) {
        let mut streams: Vec<u64> = self.windows.keys().copied().collect();
        streams.sort_unstable();
        for s in streams {
            self.flush(s, out);
        }
    }

    /// Steps waiting in windows, all streams together.
    pub fn pending(&self) -> usize {
        self.windows.values().map(|w| w.0.len()).sum()
    }

}

/// The transition of the window's first step over the whole window.
fn emit(gamma: f32, steps: &VecDeque<Step>) -> NStepTransition {
    let (first, last) = (&steps[0], &steps[steps.len() - 1]);
    let (mut ret, mut discount) = (0.0f64, 1.0f64);
    for s in steps {
        ret += discount * s.reward as f64;
        discount *= gamma as f64;
    }
    NStepTransition {
        obs: first.obs.clone(),
        action: first.action.clone(),
        reward: ret as f32,
        next_obs: last.next_obs.clone(),
        terminated: last.terminated,
        discount: discount as f32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn add(a: &mut NStep, step: u32, r: f32, terminated: bool, out: &mut Vec<NStepTransition>) {
        // obs = the step index, next_obs = step + 1: the transitions say where they start and end.
        a.add(7, Some(step), &[step as f32], &[0.5], r, &[step as f32 + 1.0], terminated, out);
    }

    /// A hand-computed example: n = 3, gamma = 0.5, an episode of 5 steps
    /// that terminates, then one of 4 steps truncated by its time limit.
    #[test]
    fn targets_equal_a_hand_computed_example_with_a_termination_and_a_truncation() {
        let mut a = NStep::new(3, 0.5);
        let mut out = vec![];
        let rewards = [1.0, 2.0, 4.0, 8.0, 16.0];
        for (t, r) in rewards.iter().enumerate() {
            add(&mut a, t as u32, *r, t == 4, &mut out);
        }
        let got: Vec<(f32, f32, f32, bool, f32)> = out.iter().map(|t| (t.obs[0], t.reward, t.next_obs[0], t.terminated, t.discount)).collect();
        assert_eq!(
            got,
            vec![
                // s_0: 1 + 0.5*2 + 0.25*4 = 3, bootstraps from s_3 with 0.125.
                (0.0, 3.0, 3.0, false, 0.125),
                (1.0, 2.0 + 2.0 + 2.0, 4.0, false, 0.125),
                // s_2's window ends at the termination (s_5): no bootstrap.
                (2.0, 4.0 + 4.0 + 4.0, 5.0, true, 0.125),
                // Inside the window of the termination: shorter returns, still terminated.
                (3.0, 8.0 + 8.0, 5.0, true, 0.25),
                (4.0, 16.0, 5.0, true, 0.5),
            ]
        );
        assert_eq!(a.pending(), 0);
        // The next episode: 4 steps, the last truncated (the caller flushes).
        out.clear();
        for t in 0..4 {
            add(&mut a, t, 1.0, false, &mut out);
        }
        a.flush(7, &mut out);
        let got: Vec<(f32, f32, f32, bool, f32)> = out.iter().map(|t| (t.obs[0], t.reward, t.next_obs[0], t.terminated, t.discount)).collect();
        assert_eq!(
            got,
            vec![
                (0.0, 1.75, 3.0, false, 0.125),
                (1.0, 1.75, 4.0, false, 0.125),
                // Inside the truncated window: bootstrapped from s_4, the state the time limit cut.
                (2.0, 1.5, 4.0, false, 0.25),
                (3.0, 1.0, 4.0, false, 0.5),
            ]
        );
    }

    #[test]
    fn a_gap_or_a_new_episode_ends_the_window_and_streams_do_not_mix() {
        let mut a = NStep::new(3, 0.5);
        let mut out = vec![];
        add(&mut a, 0, 1.0, false, &mut out);
        add(&mut a, 1, 1.0, false, &mut out);
        // Step 2 was lost: the window of steps 0 and 1 bootstraps from s_2.
        add(&mut a, 3, 1.0, false, &mut out);
        assert_eq!(out.iter().map(|t| (t.obs[0], t.next_obs[0], t.discount)).collect::<Vec<_>>(), vec![(0.0, 2.0, 0.25), (1.0, 2.0, 0.5)]);
        out.clear();
        // Another stream interleaved: its own window.
        a.add(8, Some(0), &[100.0], &[0.5], 1.0, &[101.0], false, &mut out);
        add(&mut a, 4, 1.0, false, &mut out);
        assert!(out.is_empty());
        add(&mut a, 5, 1.0, false, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].obs[0], out[0].next_obs[0]), (3.0, 6.0));
        // A step 0 on stream 7: a new episode, the old window flushed first.
        out.clear();
        add(&mut a, 0, 1.0, false, &mut out);
        assert_eq!(out.iter().map(|t| t.obs[0]).collect::<Vec<_>>(), vec![4.0, 5.0]);
        assert_eq!(a.pending(), 2, "stream 8's step and stream 7's new one");
        out.clear();
        a.flush_all(&mut out);
        assert_eq!(out.len(), 2);
    }
}
