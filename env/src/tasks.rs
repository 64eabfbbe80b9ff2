//! The eleven tasks, each a transcription of gymnasium 1.4.0's
//! `gymnasium/envs/mujoco/<task>_v5.py` with its default constructor options.
//!
//! numpy dtype rules that matter for bitwise parity (numpy 2, NEP 50):
//! `weight * np.sum(np.square(action))` with a float32 action is computed in
//! float32 (a Python float is a "weak" scalar), so those control costs are
//! `f32` here; costs over `data.ctrl` or `data.cfrc_ext` are float64. Sums use
//! numpy's pairwise order ([`super::numpy::sum`]); `np.linalg.norm` of a
//! short vector is OpenBLAS's `ddot`, a chain of fused multiply-adds;
//! `np.einsum('b,bj->j')` is a left-to-right sum of products.
use mujoco_rs::prelude::*;
use rand::Rng;
use rand_distr::StandardNormal;

use super::numpy::{sum, sum_sq};
use super::{EnvError, EnvRng, Info, Sim};

/// Which Gymnasium task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TaskKind {
    Hopper,
    Walker2d,
    HalfCheetah,
    Ant,
    Humanoid,
    Swimmer,
    Pusher,
    InvertedPendulum,
    InvertedDoublePendulum,
    Reacher,
    HumanoidStandup,
}

impl TaskKind {
    /// All tasks, in the env spec table's order.
    pub const ALL: [TaskKind; 11] = [
        TaskKind::Hopper,
        TaskKind::Walker2d,
        TaskKind::HalfCheetah,
        TaskKind::Ant,
        TaskKind::Humanoid,
        TaskKind::Swimmer,
        TaskKind::Pusher,
        TaskKind::InvertedPendulum,
        TaskKind::InvertedDoublePendulum,
        TaskKind::Reacher,
        TaskKind::HumanoidStandup,
    ];

    /// The task behind a Gymnasium id.
    pub fn from_id(id: &str) -> Result<TaskKind, maxent_proto::UnknownEnv> {
        Self::ALL.into_iter().find(|k| k.id() == id).ok_or_else(|| maxent_proto::UnknownEnv { id: id.to_string() })
    }

    /// The Gymnasium id.
    pub fn id(self) -> &'static str {
        match self {
            TaskKind::Hopper => "Hopper-v5",
            TaskKind::Walker2d => "Walker2d-v5",
            TaskKind::HalfCheetah => "HalfCheetah-v5",
            TaskKind::Ant => "Ant-v5",
            TaskKind::Humanoid => "Humanoid-v5",
            TaskKind::Swimmer => "Swimmer-v5",
            TaskKind::Pusher => "Pusher-v5",
            TaskKind::InvertedPendulum => "InvertedPendulum-v5",
            TaskKind::InvertedDoublePendulum => "InvertedDoublePendulum-v5",
            TaskKind::Reacher => "Reacher-v5",
            TaskKind::HumanoidStandup => "HumanoidStandup-v5",
        }
    }

    /// The default `xml_file` of the v5 task.
    pub fn xml_file(self) -> &'static str {
        match self {
            TaskKind::Hopper => "hopper.xml",
            TaskKind::Walker2d => "walker2d_v5.xml",
            TaskKind::HalfCheetah => "half_cheetah.xml",
            TaskKind::Ant => "ant.xml",
            TaskKind::Humanoid => "humanoid.xml",
            TaskKind::Swimmer => "swimmer.xml",
            TaskKind::Pusher => "pusher_v5.xml",
            TaskKind::InvertedPendulum => "inverted_pendulum.xml",
            TaskKind::InvertedDoublePendulum => "inverted_double_pendulum.xml",
            TaskKind::Reacher => "reacher.xml",
            TaskKind::HumanoidStandup => "humanoidstandup.xml",
        }
    }

    /// The default `frame_skip` of the v5 task.
    pub fn frame_skip(self) -> usize {
        match self {
            TaskKind::Hopper | TaskKind::Walker2d | TaskKind::Swimmer => 4,
            TaskKind::Reacher | TaskKind::InvertedPendulum => 2,
            TaskKind::HalfCheetah
            | TaskKind::Ant
            | TaskKind::Humanoid
            | TaskKind::Pusher
            | TaskKind::InvertedDoublePendulum
            | TaskKind::HumanoidStandup => 5,
        }
    }
}

/// What a task's step returns before the time limit is applied.
pub(crate) struct StepOut {
    pub reward: f64,
    pub terminated: bool,
    pub unstable: bool,
}

/// A task bound to a model: the body ids it reads, precomputed constants.
pub(crate) struct Task {
    kind: TaskKind,
    /// Body ids the task reads (torso / tips_arm, object, goal / fingertip, target).
    bodies: [usize; 3],
    /// `model.body_mass.sum()` (numpy's order), for Humanoid's centre of mass.
    total_mass: f64,
    /// gymnasium's `init_qpos` (`qpos0`).
    init_qpos: Vec<f64>,
}

/// `np.random.uniform(low, high)`: `low + (high - low) * U[0, 1)`.
fn uniform(rng: &mut EnvRng, low: f64, high: f64) -> f64 {
    low + (high - low) * rng.random::<f64>()
}

/// `np.linalg.norm(v)` for a short float64 vector: `sqrt` of OpenBLAS's
/// `ddot`, whose scalar loop is a chain of fused multiply-adds.
fn norm(v: &[f64]) -> f64 {
    let mut acc = v[0] * v[0];
    for &x in &v[1..] {
        acc = x.mul_add(x, acc);
    }
    acc.sqrt()
}

fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn clip(x: f64, lo: f64, hi: f64) -> f64 {
    // np.clip: max(min(x, hi), lo), NaN propagates.
    if x.is_nan() {
        x
    } else {
        x.min(hi).max(lo)
    }
}

/// `weight * np.sum(np.square(action))` for a float32 action: all float32.
fn ctrl_cost_f32(weight: f64, action: &[f32]) -> f32 {
    weight as f32 * sum_sq(action)
}

fn body_id(sim: &Sim, kind: TaskKind, name: &str) -> Result<usize, EnvError> {
    sim.model.name_to_id(MjtObjBase::mjOBJ_BODY, name).ok_or_else(|| EnvError::ModelMismatch {
        id: kind.id().into(),
        msg: format!("no body named {name:?}"),
    })
}

impl Task {
    pub(crate) fn new(kind: TaskKind, sim: &Sim) -> Result<Task, EnvError> {
        let bodies = match kind {
            TaskKind::Pusher => {
                [body_id(sim, kind, "tips_arm")?, body_id(sim, kind, "object")?, body_id(sim, kind, "goal")?]
            }
            TaskKind::Reacher => [body_id(sim, kind, "fingertip")?, body_id(sim, kind, "target")?, 0],
            // Ant's `main_body=1`: the torso, by index.
            TaskKind::Ant => [1, 0, 0],
            _ => [0, 0, 0],
        };
        let needs_site = matches!(kind, TaskKind::InvertedDoublePendulum);
        if needs_site && sim.model.ffi().nsite < 1 {
            return Err(EnvError::ModelMismatch { id: kind.id().into(), msg: "the model has no site".into() });
        }
        Ok(Task { kind, bodies, total_mass: sum(sim.model.body_mass()), init_qpos: sim.init_qpos().to_vec() })
    }

    /// Humanoid's `mass_center`: `einsum('b,bj->j', body_mass, xipos) / body_mass.sum()`, x and y.
    fn mass_center(&self, sim: &Sim) -> [f64; 2] {
        let mut num = [0.0f64; 3];
        for (m, x) in sim.model.body_mass().iter().zip(sim.data.xipos()) {
            for j in 0..3 {
                num[j] += m * x[j];
            }
        }
        [num[0] / self.total_mass, num[1] / self.total_mass]
    }

    /// gymnasium's `reset_model` (after `mj_resetData`): noise, then `set_state`.
    pub(crate) fn reset_model(&mut self, sim: &mut Sim, rng: &mut EnvRng) {
        let (nq, nv) = (sim.nq(), sim.nv());
        let init_qpos = &self.init_qpos;
        // init_qvel is zero for every task (a fresh MjData).
        let mut qpos: Vec<f64>;
        let mut qvel: Vec<f64>;
        let uniform_noise = |rng: &mut EnvRng, base: &[f64], scale: f64| -> Vec<f64> {
            base.iter().map(|&b| b + uniform(rng, -scale, scale)).collect()
        };
        match self.kind {
            TaskKind::Hopper | TaskKind::Walker2d => {
                qpos = uniform_noise(rng, init_qpos, 5e-3);
                qvel = uniform_noise(rng, &vec![0.0; nv], 5e-3);
            }
            TaskKind::Swimmer => {
                qpos = uniform_noise(rng, init_qpos, 0.1);
                qvel = uniform_noise(rng, &vec![0.0; nv], 0.1);
            }
            TaskKind::Humanoid | TaskKind::HumanoidStandup => {
                qpos = uniform_noise(rng, init_qpos, 1e-2);
                qvel = uniform_noise(rng, &vec![0.0; nv], 1e-2);
            }
            TaskKind::InvertedPendulum => {
                qpos = uniform_noise(rng, init_qpos, 1e-2);
                qvel = uniform_noise(rng, &vec![0.0; nv], 1e-2);
            }
            TaskKind::HalfCheetah | TaskKind::Ant => {
                qpos = uniform_noise(rng, init_qpos, 0.1);
                qvel = (0..nv).map(|_| 0.0 + 0.1 * rng.sample::<f64, _>(StandardNormal)).collect();
            }
            TaskKind::InvertedDoublePendulum => {
                qpos = uniform_noise(rng, init_qpos, 0.1);
                qvel = (0..nv).map(|_| 0.0 + rng.sample::<f64, _>(StandardNormal) * 0.1).collect();
            }
            TaskKind::Pusher => {
                let goal = [0.0, 0.0];
                let cylinder = loop {
                    let c = [uniform(rng, -0.3, 0.0), uniform(rng, -0.2, 0.2)];
                    if norm(&[c[0] - goal[0], c[1] - goal[1]]) > 0.17 {
                        break c;
                    }
                };
                qpos = init_qpos.clone();
                qpos[nq - 4..nq - 2].copy_from_slice(&cylinder);
                qpos[nq - 2..].copy_from_slice(&goal);
                qvel = uniform_noise(rng, &vec![0.0; nv], 0.005);
                qvel[nv - 4..].fill(0.0);
            }
            TaskKind::Reacher => {
                qpos = init_qpos.iter().map(|&b| uniform(rng, -0.1, 0.1) + b).collect();
                let goal = loop {
                    let g = [uniform(rng, -0.2, 0.2), uniform(rng, -0.2, 0.2)];
                    if norm(&g) < 0.2 {
                        break g;
                    }
                };
                qpos[nq - 2..].copy_from_slice(&goal);
                qvel = uniform_noise(rng, &vec![0.0; nv], 0.005);
                qvel[nv - 2..].fill(0.0);
            }
        }
        sim.set_state(&qpos, &qvel);
    }

    /// gymnasium's `_get_reset_info`.
    pub(crate) fn reset_info(&self, sim: &Sim, info: &mut Info) {
        let q = sim.qpos();
        match self.kind {
            TaskKind::Hopper | TaskKind::Walker2d => {
                info.push("x_position", q[0]);
                info.push("z_distance_from_origin", q[1] - self.init_qpos[1]);
            }
            TaskKind::HalfCheetah => info.push("x_position", q[0]),
            TaskKind::Ant | TaskKind::Swimmer | TaskKind::Humanoid => {
                info.push("x_position", q[0]);
                info.push("y_position", q[1]);
                info.push("distance_from_origin", norm(&q[0..2]));
            }
            TaskKind::HumanoidStandup => {
                info.push("x_position", q[0]);
                info.push("y_position", q[1]);
                info.push("z_distance_from_origin", q[2] - self.init_qpos[2]);
            }
            _ => {}
        }
    }

    /// gymnasium's `_get_obs`.
    pub(crate) fn obs(&self, sim: &Sim, out: &mut Vec<f64>) {
        let d = &sim.data;
        let (q, v) = (d.qpos(), d.qvel());
        match self.kind {
            TaskKind::Hopper | TaskKind::Walker2d => {
                out.extend_from_slice(&q[1..]);
                out.extend(v.iter().map(|&x| clip(x, -10.0, 10.0)));
            }
            TaskKind::HalfCheetah => {
                out.extend_from_slice(&q[1..]);
                out.extend_from_slice(v);
            }
            TaskKind::Swimmer => {
                out.extend_from_slice(&q[2..]);
                out.extend_from_slice(v);
            }
            TaskKind::Ant => {
                out.extend_from_slice(&q[2..]);
                out.extend_from_slice(v);
                for f in &d.cfrc_ext()[1..] {
                    out.extend(f.iter().map(|&x| clip(x, -1.0, 1.0)));
                }
            }
            TaskKind::Humanoid | TaskKind::HumanoidStandup => {
                out.extend_from_slice(&q[2..]);
                out.extend_from_slice(v);
                for c in &d.cinert()[1..] {
                    out.extend_from_slice(c);
                }
                for c in &d.cvel()[1..] {
                    out.extend_from_slice(c);
                }
                out.extend_from_slice(&d.qfrc_actuator()[6..]);
                for c in &d.cfrc_ext()[1..] {
                    out.extend_from_slice(c);
                }
            }
            TaskKind::Pusher => {
                out.extend_from_slice(&q[..7]);
                out.extend_from_slice(&v[..7]);
                for &b in &self.bodies {
                    out.extend_from_slice(&d.xpos()[b]);
                }
            }
            TaskKind::Reacher => {
                out.extend(q[..2].iter().map(|t| t.cos()));
                out.extend(q[..2].iter().map(|t| t.sin()));
                out.extend_from_slice(&q[2..]);
                out.extend_from_slice(&v[..2]);
                let diff = sub3(d.xpos()[self.bodies[0]], d.xpos()[self.bodies[1]]);
                out.extend_from_slice(&diff[..2]);
            }
            TaskKind::InvertedPendulum => {
                out.extend_from_slice(q);
                out.extend_from_slice(v);
            }
            TaskKind::InvertedDoublePendulum => {
                out.push(q[0]);
                out.extend(q[1..].iter().map(|t| t.sin()));
                out.extend(q[1..].iter().map(|t| t.cos()));
                out.extend(v.iter().map(|&x| clip(x, -10.0, 10.0)));
                out.push(clip(d.qfrc_constraint()[0], -10.0, 10.0));
            }
        }
    }

    /// gymnasium's `step` up to (not including) the `TimeLimit` wrapper.
    pub(crate) fn step(&self, sim: &mut Sim, action: &[f32], info: &mut Info) -> StepOut {
        match self.kind {
            TaskKind::Hopper | TaskKind::Walker2d => self.step_hopper_or_walker2d(sim, action, info),
            TaskKind::HalfCheetah => self.step_half_cheetah(sim, action, info),
            TaskKind::Swimmer => self.step_swimmer(sim, action, info),
            TaskKind::Ant => self.step_ant(sim, action, info),
            TaskKind::Humanoid => self.step_humanoid(sim, action, info),
            TaskKind::HumanoidStandup => self.step_humanoid_standup(sim, action, info),
            TaskKind::Pusher => self.step_pusher(sim, action, info),
            TaskKind::Reacher => self.step_reacher(sim, action, info),
            TaskKind::InvertedPendulum => self.step_inverted_pendulum(sim, action, info),
            TaskKind::InvertedDoublePendulum => self.step_inverted_double_pendulum(sim, action, info),
        }
    }

    /// Hopper and Walker2d's reward and termination (gymnasium's `step`).
    fn step_hopper_or_walker2d(&self, sim: &mut Sim, action: &[f32], info: &mut Info) -> StepOut {
        let dt = sim.dt();
        let x_before = sim.qpos()[0];
        let unstable = sim.do_simulation(action);
        let q = sim.qpos();
        let x_after = q[0];
        let x_velocity = (x_after - x_before) / dt;
        let (z, angle) = (q[1], q[2]);
        let healthy = if self.kind == TaskKind::Hopper {
            let state_ok = q[2..].iter().chain(sim.qvel()).all(|&s| -100.0 < s && s < 100.0);
            state_ok && 0.7 < z && z < f64::INFINITY && -0.2 < angle && angle < 0.2
        } else {
            0.8 < z && z < 2.0 && -1.0 < angle && angle < 1.0
        };
        let forward_reward = 1.0 * x_velocity;
        let healthy_reward = if healthy { 1.0 } else { 0.0 };
        let ctrl_cost = ctrl_cost_f32(1e-3, action);
        let reward = (forward_reward + healthy_reward) - ctrl_cost as f64;
        info.push("x_position", x_after);
        info.push("z_distance_from_origin", q[1] - self.init_qpos[1]);
        info.push("x_velocity", x_velocity);
        info.push("reward_forward", forward_reward);
        info.push("reward_ctrl", -ctrl_cost as f64);
        info.push("reward_survive", healthy_reward);
        StepOut { reward, terminated: !healthy, unstable }
    }

    /// HalfCheetah's reward and termination (gymnasium's `step`).
    fn step_half_cheetah(&self, sim: &mut Sim, action: &[f32], info: &mut Info) -> StepOut {
        let dt = sim.dt();
        let x_before = sim.qpos()[0];
        let unstable = sim.do_simulation(action);
        let x_after = sim.qpos()[0];
        let x_velocity = (x_after - x_before) / dt;
        let forward_reward = 1.0 * x_velocity;
        let ctrl_cost = ctrl_cost_f32(0.1, action);
        let reward = forward_reward - ctrl_cost as f64;
        info.push("x_position", x_after);
        info.push("x_velocity", x_velocity);
        info.push("reward_forward", forward_reward);
        info.push("reward_ctrl", -ctrl_cost as f64);
        StepOut { reward, terminated: false, unstable }
    }

    /// Swimmer's reward and termination (gymnasium's `step`).
    fn step_swimmer(&self, sim: &mut Sim, action: &[f32], info: &mut Info) -> StepOut {
        let dt = sim.dt();
        let before = [sim.qpos()[0], sim.qpos()[1]];
        let unstable = sim.do_simulation(action);
        let after = [sim.qpos()[0], sim.qpos()[1]];
        let x_velocity = (after[0] - before[0]) / dt;
        let y_velocity = (after[1] - before[1]) / dt;
        let forward_reward = 1.0 * x_velocity;
        let ctrl_cost = ctrl_cost_f32(1e-4, action);
        let reward = forward_reward - ctrl_cost as f64;
        info.push("x_position", after[0]);
        info.push("y_position", after[1]);
        info.push("distance_from_origin", norm(&after));
        info.push("x_velocity", x_velocity);
        info.push("y_velocity", y_velocity);
        info.push("reward_forward", forward_reward);
        info.push("reward_ctrl", -ctrl_cost as f64);
        StepOut { reward, terminated: false, unstable }
    }

    /// Ant's reward and termination (gymnasium's `step`).
    fn step_ant(&self, sim: &mut Sim, action: &[f32], info: &mut Info) -> StepOut {
        let dt = sim.dt();
        let torso = self.bodies[0];
        let before = sim.data.xpos()[torso];
        let unstable = sim.do_simulation(action);
        let after = sim.data.xpos()[torso];
        let x_velocity = (after[0] - before[0]) / dt;
        let y_velocity = (after[1] - before[1]) / dt;
        let (q, v) = (sim.qpos(), sim.qvel());
        let healthy = q.iter().chain(v).all(|s| s.is_finite()) && 0.2 <= q[2] && q[2] <= 1.0;
        let forward_reward = x_velocity * 1.0;
        let healthy_reward = if healthy { 1.0 } else { 0.0 };
        let ctrl_cost = ctrl_cost_f32(0.5, action);
        let clipped: Vec<f64> =
            sim.data.cfrc_ext().iter().flatten().map(|&x| clip(x, -1.0, 1.0)).collect();
        let contact_cost = 5e-4 * sum_sq(&clipped);
        let costs = ctrl_cost as f64 + contact_cost;
        let reward = (forward_reward + healthy_reward) - costs;
        info.push("x_position", q[0]);
        info.push("y_position", q[1]);
        info.push("distance_from_origin", norm(&q[0..2]));
        info.push("x_velocity", x_velocity);
        info.push("y_velocity", y_velocity);
        info.push("reward_forward", forward_reward);
        info.push("reward_ctrl", -ctrl_cost as f64);
        info.push("reward_contact", -contact_cost);
        info.push("reward_survive", healthy_reward);
        StepOut { reward, terminated: !healthy, unstable }
    }

    /// Humanoid's reward and termination (gymnasium's `step`).
    fn step_humanoid(&self, sim: &mut Sim, action: &[f32], info: &mut Info) -> StepOut {
        let dt = sim.dt();
        let before = self.mass_center(sim);
        let unstable = sim.do_simulation(action);
        let after = self.mass_center(sim);
        let x_velocity = (after[0] - before[0]) / dt;
        let y_velocity = (after[1] - before[1]) / dt;
        let q = sim.qpos();
        let healthy = 1.0 < q[2] && q[2] < 2.0;
        let forward_reward = 1.25 * x_velocity;
        let healthy_reward = if healthy { 5.0 } else { 0.0 };
        let ctrl_cost = 0.1 * sum_sq(sim.data.ctrl());
        let flat: Vec<f64> = sim.data.cfrc_ext().iter().flatten().copied().collect();
        let contact_cost = clip(5e-7 * sum_sq(&flat), f64::NEG_INFINITY, 10.0);
        let reward = (forward_reward + healthy_reward) - (ctrl_cost + contact_cost);
        info.push("x_position", q[0]);
        info.push("y_position", q[1]);
        info.push("distance_from_origin", norm(&q[0..2]));
        info.push("x_velocity", x_velocity);
        info.push("y_velocity", y_velocity);
        info.push("reward_survive", healthy_reward);
        info.push("reward_forward", forward_reward);
        info.push("reward_ctrl", -ctrl_cost);
        info.push("reward_contact", -contact_cost);
        StepOut { reward, terminated: !healthy, unstable }
    }

    /// HumanoidStandup's reward and termination (gymnasium's `step`).
    fn step_humanoid_standup(&self, sim: &mut Sim, action: &[f32], info: &mut Info) -> StepOut {
        let unstable = sim.do_simulation(action);
        let q = sim.qpos();
        let uph_cost = (q[2] - 0.0) / sim.model.opt().timestep;
        let quad_ctrl_cost = 0.1 * sum_sq(sim.data.ctrl());
        let flat: Vec<f64> = sim.data.cfrc_ext().iter().flatten().copied().collect();
        let quad_impact_cost = clip(5e-7 * sum_sq(&flat), f64::NEG_INFINITY, 10.0);
        let reward = uph_cost - quad_ctrl_cost - quad_impact_cost + 1.0;
        info.push("x_position", q[0]);
        info.push("y_position", q[1]);
        info.push("z_distance_from_origin", q[2] - self.init_qpos[2]);
        info.push("reward_linup", uph_cost);
        info.push("reward_quadctrl", -quad_ctrl_cost);
        info.push("reward_impact", -quad_impact_cost);
        StepOut { reward, terminated: false, unstable }
    }

    /// Pusher's reward and termination (gymnasium's `step`).
    fn step_pusher(&self, sim: &mut Sim, action: &[f32], info: &mut Info) -> StepOut {
        let unstable = sim.do_simulation(action);
        let xpos = sim.data.xpos();
        let [tips, object, goal] = self.bodies;
        let vec_1 = sub3(xpos[object], xpos[tips]);
        let vec_2 = sub3(xpos[object], xpos[goal]);
        let reward_near = -norm(&vec_1) * 0.5;
        let reward_dist = -norm(&vec_2) * 1.0;
        let reward_ctrl = -sum_sq(action) * 0.1f32;
        let reward = (reward_dist + reward_ctrl as f64) + reward_near;
        info.push("reward_dist", reward_dist);
        info.push("reward_ctrl", reward_ctrl as f64);
        info.push("reward_near", reward_near);
        StepOut { reward, terminated: false, unstable }
    }

    /// Reacher's reward and termination (gymnasium's `step`).
    fn step_reacher(&self, sim: &mut Sim, action: &[f32], info: &mut Info) -> StepOut {
        let unstable = sim.do_simulation(action);
        let xpos = sim.data.xpos();
        let vec = sub3(xpos[self.bodies[0]], xpos[self.bodies[1]]);
        let reward_dist = -norm(&vec) * 1.0;
        let reward_ctrl = -sum_sq(action) * 1.0f32;
        let reward = reward_dist + reward_ctrl as f64;
        info.push("reward_dist", reward_dist);
        info.push("reward_ctrl", reward_ctrl as f64);
        StepOut { reward, terminated: false, unstable }
    }

    /// InvertedPendulum's reward and termination (gymnasium's `step`).
    fn step_inverted_pendulum(&self, sim: &mut Sim, action: &[f32], info: &mut Info) -> StepOut {
        let unstable = sim.do_simulation(action);
        let (q, v) = (sim.qpos(), sim.qvel());
        let finite = q.iter().chain(v).all(|x| x.is_finite());
        let terminated = !finite || q[1].abs() > 0.2;
        let reward = if terminated { 0.0 } else { 1.0 };
        info.push("reward_survive", reward);
        StepOut { reward, terminated, unstable }
    }

    /// InvertedDoublePendulum's reward and termination (gymnasium's `step`).
    fn step_inverted_double_pendulum(&self, sim: &mut Sim, action: &[f32], info: &mut Info) -> StepOut {
        let unstable = sim.do_simulation(action);
        let site = sim.data.site_xpos()[0];
        let (x, y) = (site[0], site[2]);
        let terminated = y <= 1.0;
        let v = sim.qvel();
        let (v1, v2) = (v[1], v[2]);
        let dist_penalty = 0.01 * (x * x) + (y - 2.0) * (y - 2.0);
        let vel_penalty = 1e-3 * (v1 * v1) + 5e-3 * (v2 * v2);
        let alive_bonus = 10.0 * if terminated { 0.0 } else { 1.0 };
        let reward = alive_bonus - dist_penalty - vel_penalty;
        info.push("reward_survive", alive_bonus);
        info.push("distance_penalty", -dist_penalty);
        info.push("velocity_penalty", -vel_penalty);
        StepOut { reward, terminated, unstable }
    }
}
