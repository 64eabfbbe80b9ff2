"""The PyTorch side of scripts/bench-learner.sh: SAC v2 updates per second on
CPU (float32), the same update `learner bench --algo sac` times, printed as
one JSON line.

  torch_sac_update.py [--updates N] [--threads T] [--json]
                      [--adam fused|foreach|single] [--polyak lerp|mul-add|loop]
                      [--critic-opt joint|per-net] [--actor-grads inputs|all]
                      [--autocast-bf16] [--profile]

Sizes and update (learner/src/bench.rs, sac_v2.rs, policy.rs): obs 11, act 3,
batch 256, hidden 256 x 256 ReLU, twin critics Linear(14)->256->256->1 with
Polyak targets (tau 0.005), a tanh-Gaussian policy 11->256->256->6 (one head,
[mu | log_std], log_std hard-clamped to [-5, 2]), learned log alpha (target
entropy -3), Adam lr 3e-4 everywhere, gamma 0.99; minibatches sampled
uniformly (with replacement) from a 10k replay buffer of uniform synthetic
data, the sampling timed in. One update, CleanRL style:

  critic: y = r + gamma (1 - d) (min(Q1', Q2')(s', a') - alpha log pi(a'|s'))
          under no_grad; loss = 0.5 mse(Q1(s, a), y) + 0.5 mse(Q2(s, a), y); step
  actor:  loss = mean(alpha log pi(a~|s) - min(Q1, Q2)(s, a~)); step
  alpha:  loss = -mean(exp(log_alpha) (log pi + target_entropy).detach()); step
  Polyak on both target critics.

Speed choices (defaults are the fastest measured on the 2-core dev box, torch
2.15.0): fused CPU Adam; one Adam over both critics (as CleanRL's
q_optimizer; the same arithmetic as one per critic, which --critic-opt per-net
does, and ~4% faster), one for the actor, one for log alpha; Polyak as one
torch._foreach_lerp_ over all target tensors; the actor loss backpropagates
into the actor's parameters only (backward(inputs=...)), so no critic weight
gradients are computed there, as in the Rust learner (plain CleanRL computes
and discards them: --actor-grads all); the log-density uses the closed form
(no torch.distributions). The flags switch to the alternatives so they can be
compared. --autocast-bf16 runs the forward passes under
torch.autocast("cpu", dtype=torch.bfloat16) (bf16 matmuls through oneDNN,
AMX where the CPU has it; fp32 weights and optimiser), PyTorch's own
counterpart of `learner bench --matmul bf16`.

Output keys: impl ("torch"), threads, updates, seconds (wall clock of the
timed updates, after 50 untimed warmup updates), updates_per_s, torch
(version), adam, polyak, critic_opt, actor_grads, omp_wait_policy (the
environment's OMP_WAIT_POLICY, null if unset), autocast ("bf16" or null). --profile also prints, on
stderr, a torch.profiler table of where the time of 200 updates goes.
"""
import argparse
import json
import math
import os
import sys
import time

import torch
from torch import nn

OBS, ACT, BATCH, HIDDEN, BUFFER = 11, 3, 256, 256, 10_000
GAMMA, TAU, LR = 0.99, 0.005, 3e-4
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
TARGET_ENTROPY = -float(ACT)
HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
LN2 = math.log(2.0)
WARMUP = 50


def mlp(i, o):
    return nn.Sequential(nn.Linear(i, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, o))


def sample_action(actor, obs):
    """a = tanh(mu + sigma eps) and log pi(a|s), summed over action dims."""
    mu, raw = actor(obs).chunk(2, dim=1)
    log_std = raw.clamp(LOG_STD_MIN, LOG_STD_MAX)
    eps = torch.randn_like(mu)
    u = mu + log_std.exp() * eps
    # log N(u; mu, sigma) - log(1 - tanh(u)^2), the latter as 2 (log 2 - u - softplus(-2u)).
    log_pi = (-0.5 * eps * eps - log_std - HALF_LOG_2PI) - 2.0 * (LN2 - u - nn.functional.softplus(-2.0 * u))
    return torch.tanh(u), log_pi.sum(1, keepdim=True)


class Sac:
    def __init__(self, adam, polyak, critic_opt, actor_grads, autocast=False):
        torch.manual_seed(0)
        self.ac = lambda: torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast)
        self.actor = mlp(OBS, 2 * ACT)
        self.qf1, self.qf2 = mlp(OBS + ACT, 1), mlp(OBS + ACT, 1)
        self.qf1_t, self.qf2_t = mlp(OBS + ACT, 1), mlp(OBS + ACT, 1)
        self.qf1_t.load_state_dict(self.qf1.state_dict())
        self.qf2_t.load_state_dict(self.qf2.state_dict())
        for p in list(self.qf1_t.parameters()) + list(self.qf2_t.parameters()):
            p.requires_grad_(False)
        self.log_alpha = torch.zeros(1, requires_grad=True)
        self.alpha = self.log_alpha.exp().item()
        kw = {"fused": {"fused": True}, "foreach": {"foreach": True}, "single": {"foreach": False}}[adam]
        opt = lambda ps: torch.optim.Adam(ps, lr=LR, **kw)
        q1p, q2p = list(self.qf1.parameters()), list(self.qf2.parameters())
        self.q_opts = [opt(q1p), opt(q2p)] if critic_opt == "per-net" else [opt(q1p + q2p)]
        self.actor_params = list(self.actor.parameters())
        self.actor_opt = opt(self.actor_params)
        self.alpha_opt = opt([self.log_alpha])
        self.targets = list(self.qf1_t.parameters()) + list(self.qf2_t.parameters())
        self.onlines = q1p + q2p
        self.polyak = {"lerp": self._lerp, "mul-add": self._mul_add, "loop": self._loop}[polyak]
        self.actor_inputs = self.actor_params if actor_grads == "inputs" else None

    def _lerp(self):
        torch._foreach_lerp_(self.targets, self.onlines, TAU)

    def _mul_add(self):
        torch._foreach_mul_(self.targets, 1.0 - TAU)
        torch._foreach_add_(self.targets, self.onlines, alpha=TAU)

    def _loop(self):
        for t, o in zip(self.targets, self.onlines):
            t.mul_(1.0 - TAU).add_(o, alpha=TAU)

    def update(self, obs, act, rew, next_obs, done):
        alpha = self.alpha
        with torch.no_grad(), self.ac():
            next_a, next_log_pi = sample_action(self.actor, next_obs)
            next_sa = torch.cat([next_obs, next_a.float()], 1)
            min_q_next = torch.min(self.qf1_t(next_sa), self.qf2_t(next_sa)).float() - alpha * next_log_pi.float()
            y = rew + (1.0 - done) * GAMMA * min_q_next
        sa = torch.cat([obs, act], 1)
        with self.ac():
            q1, q2 = self.qf1(sa).float(), self.qf2(sa).float()
        qf_loss = 0.5 * nn.functional.mse_loss(q1, y) + 0.5 * nn.functional.mse_loss(q2, y)
        for o in self.q_opts:
            o.zero_grad()
        qf_loss.backward()
        for o in self.q_opts:
            o.step()

        with self.ac():
            a, log_pi = sample_action(self.actor, obs)
            log_pi = log_pi.float()
            sa_pi = torch.cat([obs, a.float()], 1)
            min_q_pi = torch.min(self.qf1(sa_pi), self.qf2(sa_pi)).float()
        actor_loss = (alpha * log_pi - min_q_pi).mean()
        self.actor_opt.zero_grad()
        actor_loss.backward(inputs=self.actor_inputs)
        self.actor_opt.step()

        alpha_loss = -(self.log_alpha.exp() * (log_pi.detach() + TARGET_ENTROPY)).mean()
        self.alpha_opt.zero_grad()
        alpha_loss.backward()
        self.alpha_opt.step()
        self.alpha = self.log_alpha.exp().item()

        with torch.no_grad():
            self.polyak()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--updates", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="print one JSON line (else a sentence)")
    ap.add_argument("--adam", choices=["fused", "foreach", "single"], default="fused")
    ap.add_argument("--polyak", choices=["lerp", "mul-add", "loop"], default="lerp")
    ap.add_argument("--critic-opt", choices=["joint", "per-net"], default="joint")
    ap.add_argument("--actor-grads", choices=["inputs", "all"], default="inputs")
    ap.add_argument("--autocast-bf16", action="store_true", help="forward passes under CPU bf16 autocast")
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    if args.updates <= 0 or args.threads <= 0:
        ap.error("--updates and --threads must be positive")
    torch.set_num_threads(args.threads)

    g = torch.Generator().manual_seed(1)
    u = lambda *s: torch.rand(*s, generator=g) * 2 - 1
    buf_obs, buf_act, buf_rew, buf_next = u(BUFFER, OBS), u(BUFFER, ACT), u(BUFFER, 1), u(BUFFER, OBS)
    buf_done = (torch.rand(BUFFER, 1, generator=g) < 0.01).float()

    def batch():
        i = torch.randint(0, BUFFER, (BATCH,))
        return buf_obs[i], buf_act[i], buf_rew[i], buf_next[i], buf_done[i]

    sac = Sac(args.adam, args.polyak, args.critic_opt, args.actor_grads, args.autocast_bf16)
    for _ in range(WARMUP):
        sac.update(*batch())
    t0 = time.perf_counter()
    for _ in range(args.updates):
        sac.update(*batch())
    secs = time.perf_counter() - t0
    if not math.isfinite(sac.alpha):
        sys.exit("torch_sac_update: alpha is not finite")

    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(200):
                sac.update(*batch())
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=30), file=sys.stderr)

    out = {
        "impl": "torch", "threads": args.threads, "updates": args.updates, "seconds": secs,
        "updates_per_s": args.updates / secs, "torch": torch.__version__, "adam": args.adam,
        "polyak": args.polyak, "critic_opt": args.critic_opt, "actor_grads": args.actor_grads,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "autocast": "bf16" if args.autocast_bf16 else None,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"torch: {args.updates} updates in {secs:.2f} s = {out['updates_per_s']:.1f} updates/s "
              f"(threads {args.threads}, adam {args.adam}, polyak {args.polyak})")


if __name__ == "__main__":
    main()
