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

    /// The windows, for a checkpoint (so that a resumed run's transitions
    /// are the unbroken run's): streams in ascending order, each window's
    /// steps oldest first, their values concatenated.
    pub fn state(&self) -> NStepState {
        let mut streams: Vec<u64> = self.windows.keys().copied().collect();
        streams.sort_unstable();
        let mut st = NStepState { meta: NStepMeta { clock: self.clock, windows: Vec::with_capacity(streams.len()) }, ..NStepState::default() };
        for stream in streams {
            let (steps, next, active) = &self.windows[&stream];
            st.meta.windows.push(WindowMeta { stream, next: *next, active: *active, steps: steps.len() });
            for s in steps {
                st.obs.extend_from_slice(&s.obs);
                st.actions.extend_from_slice(&s.action);
                st.rewards.push(s.reward);
                st.next_obs.extend_from_slice(&s.next_obs);
            }
        }
        st
    }

    /// Restores [`NStep::state`] of observations of `obs_dim` and actions
    /// of `act_dim` values, checked like wire data (a window of 1 to n-1
    /// steps, as the adder leaves them; sizes; finite values; distinct
    /// streams; clocks not ahead). On an error nothing changes.
    pub fn restore(&mut self, st: NStepState, obs_dim: usize, act_dim: usize) -> Result<(), String> {
        let NStepState { meta, obs, actions, rewards, next_obs } = st;
        let total: usize = meta.windows.iter().map(|w| w.steps).sum();
        if meta.windows.len() > MAX_STREAMS {
            return Err(format!("{} n-step windows (at most {MAX_STREAMS})", meta.windows.len()));
        }
        if let Some(w) = meta.windows.iter().find(|w| w.steps == 0 || w.steps >= self.n || w.active > meta.clock) {
            return Err(format!("stream {}'s window: {} steps (1 to {} for --n-step {}), active at {} (clock {})", w.stream, w.steps, self.n - 1, self.n, w.active, meta.clock));
        }
        if meta.windows.windows(2).any(|p| p[0].stream >= p[1].stream) {
            return Err("n-step windows out of order or repeated".into());
        }
        if rewards.len() != total || obs.len() != total * obs_dim || next_obs.len() != total * obs_dim || actions.len() != total * act_dim {
            return Err(format!("n-step windows of {total} steps with {} rewards, {} obs, {} next_obs, {} action values", rewards.len(), obs.len(), next_obs.len(), actions.len()));
        }
        if ![&obs, &actions, &rewards, &next_obs].iter().all(|v| v.iter().all(|x| x.is_finite())) {
            return Err("a NaN or an infinity in the n-step windows".into());
        }
        let mut windows = HashMap::with_capacity(meta.windows.len());
        let mut k = 0;
        for w in &meta.windows {
            let mut steps = VecDeque::with_capacity(self.n);
            for _ in 0..w.steps {
                steps.push_back(Step {
                    obs: obs[k * obs_dim..(k + 1) * obs_dim].to_vec(),
                    action: actions[k * act_dim..(k + 1) * act_dim].to_vec(),
                    reward: rewards[k],
                    next_obs: next_obs[k * obs_dim..(k + 1) * obs_dim].to_vec(),
                    // A terminated step leaves its window at once: none waits.
                    terminated: false,
                });
                k += 1;
            }
            windows.insert(w.stream, (steps, w.next, w.active));
        }
        (self.windows, self.clock) = (windows, meta.clock);
        Ok(())
    }
}

/// The adder's windows as a checkpoint holds them: [`NStepMeta`] (JSON in
/// the metadata) and the steps' values (f32 tensors, exact).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NStepState {
    pub meta: NStepMeta,
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub next_obs: Vec<f32>,
}

/// The adder's clock and, per stream in ascending order, its window's shape.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NStepMeta {
    pub clock: u64,
    pub windows: Vec<WindowMeta>,
}

/// One stream's window: the step it expects next, when it was last active
/// (the adder's clock), how many steps wait in it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindowMeta {
    pub stream: u64,
    pub next: Option<u32>,
    pub active: u64,
    pub steps: usize,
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

    /// The windows saved mid-episode and restored into a fresh adder: the
    /// same transitions leave it as from the unbroken one; bad states are
    /// refused and change nothing.
    #[test]
    fn windows_survive_a_checkpoint_and_bad_ones_are_refused() {
        let mut unbroken = NStep::new(3, 0.5);
        let (mut out, mut expected) = (vec![], vec![]);
        for t in 0..4 {
            add(&mut unbroken, t, t as f32, false, &mut out);
        }
        unbroken.add(8, None, &[100.0], &[0.25], 1.0, &[101.0], false, &mut out);
        let st = unbroken.state();
        assert_eq!(st.meta.windows.iter().map(|w| (w.stream, w.steps)).collect::<Vec<_>>(), vec![(7, 2), (8, 1)]);
        let mut resumed = NStep::new(3, 0.5);
        resumed.restore(st.clone(), 1, 1).unwrap();
        assert_eq!(resumed, unbroken);
        for (a, o) in [(&mut unbroken, &mut expected), (&mut resumed, &mut out)] {
            o.clear();
            add(a, 4, 4.0, false, o);
            add(a, 5, 5.0, true, o);
            a.add(8, None, &[101.0], &[0.25], 1.0, &[102.0], false, o);
            a.flush_all(o);
        }
        assert_eq!(out, expected);
        assert!(!out.is_empty());
        let mut fresh = NStep::new(3, 0.5);
        let bad = |f: &dyn Fn(&mut NStepState)| {
            let mut b = st.clone();
            f(&mut b);
            b
        };
        for b in [
            bad(&|b| b.meta.windows[0].steps = 3),
            bad(&|b| b.meta.windows[1].stream = 7),
            bad(&|b| b.meta.windows[0].active = b.meta.clock + 1),
            bad(&|b| b.rewards.push(1.0)),
            bad(&|b| b.obs[0] = f32::NAN),
        ] {
            assert!(fresh.restore(b, 1, 1).is_err());
            assert_eq!(fresh, NStep::new(3, 0.5));
        }
        assert!(fresh.restore(st, 2, 1).is_err(), "another obs_dim");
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
