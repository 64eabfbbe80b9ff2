"""ArmReach-v0: a user's own MuJoCo env for maxent, as a gymnasium
`MujocoEnv` subclass (the model is `arm.xml` beside this file).

A two-link planar arm moves its tip to a target drawn at each reset.
Observation (10): cos and sin of both joint angles, both joint speeds, the
target's x and y, and the vector from the target to the tip. Action (2):
the two joint torques in [-1, 1]. Reward: minus the tip's distance to the
target, minus 0.01 times the squared torques (at most 0 a step). 100 steps
an episode.

    import arm_reach                 # registers ArmReach-v0
    env = gymnasium.make("ArmReach-v0")

maxent's Python actor: `maxent-actor --import arm_reach --env ArmReach-v0 ...`
(or `--env arm_reach:make` without registering).
"""
import os

import gymnasium
import numpy as np
from gymnasium.envs.mujoco import MujocoEnv
from gymnasium.spaces import Box

XML = os.path.join(os.path.dirname(os.path.abspath(__file__)), "arm.xml")
REACH = 0.35  # the arm's length: targets are drawn inside it


class ArmReachEnv(MujocoEnv):
    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 50}

    def __init__(self, frame_skip=2, ctrl_cost=0.01, **kwargs):
        self.ctrl_cost = ctrl_cost
        obs_space = Box(-np.inf, np.inf, shape=(10,), dtype=np.float64)
        MujocoEnv.__init__(self, XML, frame_skip, observation_space=obs_space, **kwargs)
        self.metadata["render_fps"] = int(np.round(1.0 / self.dt))

    def _target(self):
        return self.data.mocap_pos[0][:2].copy()

    def _tip(self):
        return self.data.site("tip").xpos[:2].copy()

    def _get_obs(self):
        q, v = self.data.qpos.flat.copy(), self.data.qvel.flat.copy()
        target = self._target()
        return np.concatenate([np.cos(q), np.sin(q), v, target, self._tip() - target])

    def step(self, action):
        self.do_simulation(action, self.frame_skip)
        distance = float(np.linalg.norm(self._tip() - self._target()))
        ctrl = self.ctrl_cost * float(np.sum(np.square(action)))
        reward = -distance - ctrl
        return self._get_obs(), reward, False, False, {"distance": distance, "reward_ctrl": -ctrl}

    def reset_model(self):
        qpos = self.init_qpos + self.np_random.uniform(-0.1, 0.1, size=self.model.nq)
        qvel = self.init_qvel + self.np_random.uniform(-0.05, 0.05, size=self.model.nv)
        r = self.np_random.uniform(0.1, REACH * 0.95)
        a = self.np_random.uniform(-np.pi, np.pi)
        self.data.mocap_pos[0][:2] = [r * np.cos(a), r * np.sin(a)]
        self.set_state(qpos, qvel)
        return self._get_obs()


def make():
    """The factory for `--env arm_reach:make`: ArmReach-v0 with its time limit."""
    return gymnasium.make("ArmReach-v0")


gymnasium.register(id="ArmReach-v0", entry_point=ArmReachEnv, max_episode_steps=100)
