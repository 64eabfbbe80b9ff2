"""Making the actor's envs and checking them against the run's env spec.

`--env` is a Gymnasium id (`Pendulum-v1`, `Hopper-v5`, an id your package
registers) or `module:factory`, a callable that returns a `gymnasium.Env`
(called once per env) or a `gymnasium.vector.VectorEnv` (used as it is). The
actor steps a vector env whose finished sub-envs reset in the same step
(`AutoresetMode.SAME_STEP`: the last observation is in `info["final_obs"]`),
so no transition crosses an episode's end.

The env must be the run's (`check`): its id, observation size, action size
and bounds and time limit are compared with the spec the learner sent, and
any difference stops the actor before it sends anything, with both named.
"""
import importlib

import numpy as np

from .codec import EnvSpec


class EnvMismatch(ValueError):
    """The actor's env is not the run's."""


def _gym():
    import gymnasium

    return gymnasium


def _factory(env_arg):
    module, _, name = env_arg.partition(":")
    if not module or not name:
        raise ValueError(f"--env {env_arg!r}: a Gymnasium id, or module:factory")
    try:
        m = importlib.import_module(module)
    except ImportError as e:
        raise ValueError(f"--env {env_arg}: cannot import {module}: {e}") from None
    f = m
    for part in name.split("."):
        f = getattr(f, part, None)
        if f is None:
            raise ValueError(f"--env {env_arg}: {module} has no {name}")
    if not callable(f):
        raise ValueError(f"--env {env_arg}: {name} is not callable")
    return f


def make(env_arg, n, vector="sync", max_episode_steps=None):
    """(vector env, env id, time limit): `n` envs of `env_arg` with same-step
    autoreset. `max_episode_steps`: the time limit to add where the env has
    none (the time limit returned is the envs' own, else this one)."""
    gym = _gym()
    same_step = gym.vector.AutoresetMode.SAME_STEP
    if ":" in env_arg:
        factory = _factory(env_arg)
        first = factory()
        if isinstance(first, gym.vector.VectorEnv):
            mode = first.metadata.get("autoreset_mode")
            if mode != same_step:
                raise ValueError(f"--env {env_arg}: a vector env must reset in the same step (autoreset_mode=AutoresetMode.SAME_STEP), this one's is {mode}")
            return first, env_arg, time_limit(first)
        env_id = first.spec.id if getattr(first, "spec", None) is not None and first.spec.id else env_arg
        made = [first]
        own_limit = time_limit(first)

        def fn(k):
            def f():
                return made.pop() if k == 0 and made else factory()

            return f

        fns = [fn(k) for k in range(n)]
    else:
        try:
            registered = gym.spec(env_arg)
        except Exception as e:  # gymnasium raises its own error types for unknown ids
            raise ValueError(f"--env {env_arg}: {e}") from None
        env_id = env_arg
        own_limit = registered.max_episode_steps
        fns = [lambda: gym.make(env_arg) for _ in range(n)]

    def limited(f):
        def g():
            e = f()
            if max_episode_steps is not None and time_limit(e) is None:
                e = gym.wrappers.TimeLimit(e, max_episode_steps)
            return e

        return g

    fns = [limited(f) for f in fns]
    if vector == "async":
        venv = gym.vector.AsyncVectorEnv(fns, autoreset_mode=same_step)
    elif vector == "sync":
        venv = gym.vector.SyncVectorEnv(fns, autoreset_mode=same_step)
    else:
        raise ValueError(f"--vector {vector!r}: sync or async")
    return venv, env_id, own_limit if own_limit is not None else max_episode_steps


def time_limit(env):
    """The env's time limit (a `TimeLimit` wrapper's, else its spec's), or None."""
    gym = _gym()
    e = env
    while e is not None:
        if isinstance(e, gym.wrappers.TimeLimit):
            return int(e._max_episode_steps)
        e = getattr(e, "env", None)
    spec = getattr(env, "spec", None)
    return None if spec is None or spec.max_episode_steps is None else int(spec.max_episode_steps)


def spec_of(venv, env_id, steps):
    """What the actor's env looks like, as an `EnvSpec` (sizes, bounds and
    time limit `steps`; the gate's optional bounds are the learner's)."""
    gym = _gym()
    obs, act = venv.single_observation_space, venv.single_action_space
    if not isinstance(obs, gym.spaces.Box):
        raise EnvMismatch(f"{env_id}: its observations are {obs}, maxent trains on Box observations")
    if not isinstance(act, gym.spaces.Box) or len(act.shape) != 1:
        raise EnvMismatch(f"{env_id}: its actions are {act}, maxent's policies act in a 1-d Box")
    return EnvSpec(
        id=env_id,
        obs_dim=int(np.prod(obs.shape)),
        act_dim=int(act.shape[0]),
        act_low=[float(x) for x in np.asarray(act.low, dtype=np.float32)],
        act_high=[float(x) for x in np.asarray(act.high, dtype=np.float32)],
        max_episode_steps=0 if steps is None else int(steps),
    )


def check(run, ours):
    """Raises `EnvMismatch` naming both specs unless the actor's env `ours` is
    the run's `run` (id, sizes, action bounds, time limit)."""
    f32 = lambda v: [float(np.float32(x)) for x in v]
    same = (
        run.id == ours.id
        and (run.obs_dim, run.act_dim, run.max_episode_steps) == (ours.obs_dim, ours.act_dim, ours.max_episode_steps)
        and f32(run.act_low) == f32(ours.act_low)
        and f32(run.act_high) == f32(ours.act_high)
    )
    if not same:
        raise EnvMismatch(f"the run's env spec is {run.id} ({run.describe()}), this actor's env is {ours.id} ({ours.describe()})")
