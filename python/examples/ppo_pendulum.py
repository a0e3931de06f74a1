"""PPO on the paramix pendulum in NumPy alone, CleanRL-style (one file, no deep-learning
framework): N envs × T steps per update from `paramix.VecEnv`, GAE, the clipped surrogate
and value losses, Adam with global gradient clipping, running observation normalisation and
gymnasium's `NormalizeReward` over the batch. The defaults are the engine's own PPO preset
for the pendulum (docs/ppo.md): 256 envs × 16 steps, 48 updates (196 608 env steps), lr
3e-3 annealed, γ 0.9, λ 0.95, 4 epochs × 8 minibatches, 2×64 tanh actor and critic.

    python python/examples/ppo_pendulum.py             # trains, then evaluates deterministically
    python python/examples/ppo_pendulum.py --quick     # a short end-to-end run (CI)
    python python/examples/ppo_pendulum.py --json      # one JSON line with the result
"""

from __future__ import annotations

import os

# NumPy's BLAS threads and the engine's worker threads contend for the same few cores: on a
# 2-core machine a 2-thread OpenBLAS made this script 14× slower. The matrices here are small.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402 (after the thread settings, which numpy reads on import)
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import paramix  # noqa: E402


# ---------------------------------------------------------------------------- the networks


def orthogonal(rng: np.random.Generator, rows: int, cols: int, gain: float) -> np.ndarray:
    a = rng.standard_normal((max(rows, cols), min(rows, cols)))
    q, r = np.linalg.qr(a)
    q *= np.sign(np.diag(r))
    q = q if rows >= cols else q.T
    return (gain * q[:rows, :cols]).astype(np.float64)


class MLP:
    """Two tanh hidden layers and a linear head; forward keeps what backward needs."""

    def __init__(self, rng, sizes, head_gain):
        gains = [math.sqrt(2)] * (len(sizes) - 2) + [head_gain]
        self.params = []
        for (i, o), g in zip(zip(sizes[:-1], sizes[1:]), gains):
            self.params += [orthogonal(rng, i, o, g), np.zeros(o)]

    def forward(self, x):
        w1, b1, w2, b2, w3, b3 = self.params
        h1 = np.tanh(x @ w1 + b1)
        h2 = np.tanh(h1 @ w2 + b2)
        return h2 @ w3 + b3, (x, h1, h2)

    def backward(self, cache, dout):
        x, h1, h2 = cache
        _, _, w2, _, w3, _ = self.params
        dz2 = (dout @ w3.T) * (1 - h2 * h2)
        dz1 = (dz2 @ w2.T) * (1 - h1 * h1)
        return [x.T @ dz1, dz1.sum(0), h1.T @ dz2, dz2.sum(0), h2.T @ dout, dout.sum(0)]


class Adam:
    def __init__(self, params, lr, eps=1e-5, betas=(0.9, 0.999)):
        self.params, self.lr, self.eps, self.betas = params, lr, eps, betas
        self.m = [np.zeros_like(p) for p in params]
        self.v = [np.zeros_like(p) for p in params]
        self.t = 0

    def step(self, grads):
        self.t += 1
        b1, b2 = self.betas
        c1, c2 = 1 - b1**self.t, 1 - b2**self.t
        for p, g, m, v in zip(self.params, grads, self.m, self.v):
            m *= b1
            m += (1 - b1) * g
            v *= b2
            v += (1 - b2) * g * g
            p -= self.lr * (m / c1) / (np.sqrt(v / c2) + self.eps)


class RunningMeanStd:
    """gymnasium's parallel mean/variance merge."""

    def __init__(self, shape):
        self.mean, self.var, self.count = np.zeros(shape), np.ones(shape), 1e-4

    def update(self, x):
        m, v, n = x.mean(0), x.var(0), x.shape[0]
        delta, total = m - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + v * n + delta**2 * self.count * n / total) / total
        self.count = total

    def normalize(self, x):
        return np.clip((x - self.mean) / np.sqrt(self.var + 1e-8), -10, 10)


LOG_2PI = math.log(2 * math.pi)


# ---------------------------------------------------------------------------- training


def train(args) -> dict:
    rng = np.random.default_rng(args.seed)
    envs = paramix.VecEnv(args.env, args.envs, seed=args.seed, backend=args.backend, desync=True)
    # gymnasium's reward normaliser (it handles same-step autoresets); episode statistics
    # come from the engine (raw rewards) in info["episode"]
    norm_envs = gym.wrappers.vector.NormalizeReward(envs, gamma=args.gamma)
    obs_dim, act_dim = envs.obs_dim, envs.action_dim
    lo, hi = envs.single_action_space.low.astype(np.float64), envs.single_action_space.high.astype(np.float64)
    centre, half = (hi + lo) / 2, (hi - lo) / 2
    actor = MLP(rng, [obs_dim, 64, 64, act_dim], 0.01)
    critic = MLP(rng, [obs_dim, 64, 64, 1], 1.0)
    logstd = np.zeros(act_dim)
    params = actor.params + [logstd] + critic.params
    opt = Adam(params, args.lr)
    obs_rms = RunningMeanStd(obs_dim)

    n, t_len = args.envs, args.steps
    batch = n * t_len
    mb = batch // args.minibatches
    obs_buf = np.zeros((t_len, n, obs_dim))
    act_buf = np.zeros((t_len, n, act_dim))
    logp_buf = np.zeros((t_len, n))
    rew_buf = np.zeros((t_len, n))
    done_buf = np.zeros((t_len, n), bool)
    val_buf = np.zeros((t_len, n))
    boot_buf = np.zeros((t_len, n))  # V of the next obs: V(final_obs) on truncation, 0 on termination

    raw, _ = norm_envs.reset(seed=args.seed)
    obs_rms.update(raw)
    obs = obs_rms.normalize(raw)
    history = []
    first_good = None
    steps = 0
    start = time.perf_counter()
    for update in range(args.updates):
        opt.lr = args.lr * (1.0 - update / args.updates)
        returns_done = []
        for t in range(t_len):
            mean, _ = actor.forward(obs)
            value, _ = critic.forward(obs)
            std = np.exp(logstd)
            a = mean + std * rng.standard_normal(mean.shape)
            logp = (-0.5 * ((a - mean) / std) ** 2 - logstd - 0.5 * LOG_2PI).sum(1)
            env_a = (centre + half * np.clip(a, -1, 1)).astype(np.float32)
            raw, r, term, trunc, info = norm_envs.step(env_a)
            obs_buf[t], act_buf[t], logp_buf[t], val_buf[t, :] = obs, a, logp, value[:, 0]
            rew_buf[t], done_buf[t] = r, term | trunc
            obs_rms.update(raw)
            obs = obs_rms.normalize(raw)
            v_next, _ = critic.forward(obs)
            boot = v_next[:, 0].copy()
            if "final_obs" in info:
                ended = info["_final_obs"]
                v_final, _ = critic.forward(obs_rms.normalize(info["final_obs"][ended]))
                boot[ended] = np.where(trunc[ended], v_final[:, 0], 0.0)
                full = ended & (info["episode"]["l"] >= 200)
                returns_done += info["episode"]["r"][full].tolist()
            boot_buf[t] = boot
        steps += batch
        # GAE: the λ-trace is cut where an episode ended; its bootstrap is boot_buf
        adv = np.zeros((t_len, n))
        last = np.zeros(n)
        for t in reversed(range(t_len)):
            delta = rew_buf[t] + args.gamma * boot_buf[t] - val_buf[t]
            last = delta + args.gamma * args.gae_lambda * np.where(done_buf[t], 0.0, last)
            adv[t] = last
        ret = adv + val_buf

        b_obs = obs_buf.reshape(batch, obs_dim)
        b_act = act_buf.reshape(batch, act_dim)
        b_logp, b_adv, b_ret, b_val = (x.reshape(batch) for x in (logp_buf, adv, ret, val_buf))
        clipfracs = []
        for _ in range(args.epochs):
            order = rng.permutation(batch)
            for k in range(args.minibatches):
                i = order[k * mb : (k + 1) * mb]
                mean, a_cache = actor.forward(b_obs[i])
                value, c_cache = critic.forward(b_obs[i])
                std = np.exp(logstd)
                z = (b_act[i] - mean) / std
                logp = (-0.5 * z**2 - logstd - 0.5 * LOG_2PI).sum(1)
                ratio = np.exp(logp - b_logp[i])
                a_n = b_adv[i]
                a_n = (a_n - a_n.mean()) / (a_n.std() + 1e-8)
                eps = args.clip
                inside = (ratio > 1 - eps) & (ratio < 1 + eps)
                unclipped, clipped = ratio * a_n, np.clip(ratio, 1 - eps, 1 + eps) * a_n
                # d(−mean(min(unclipped, clipped)))/d logp
                takes_grad = (unclipped <= clipped) | inside
                dlogp = -np.where(takes_grad, a_n * ratio, 0.0) / mb
                dmean = (dlogp[:, None] * z / std)
                dlogstd = (dlogp[:, None] * (z**2 - 1)).sum(0)
                clipfracs.append(float((~inside).mean()))
                # clipped value loss, coefficient 0.5 on 0.5·mean(max(...))
                v = value[:, 0]
                v_clip = b_val[i] + np.clip(v - b_val[i], -eps, eps)
                l_un, l_cl = (v - b_ret[i]) ** 2, (v_clip - b_ret[i]) ** 2
                dv = np.where(l_un >= l_cl, 2 * (v - b_ret[i]), 2 * (v_clip - b_ret[i]) * (np.abs(v - b_val[i]) < eps))
                dv *= args.vf_coef * 0.5 / mb
                grads = actor.backward(a_cache, dmean) + [dlogstd] + critic.backward(c_cache, dv[:, None])
                norm = math.sqrt(sum(float((g * g).sum()) for g in grads))
                if norm > args.max_grad_norm:
                    grads = [g * (args.max_grad_norm / (norm + 1e-6)) for g in grads]
                opt.step(grads)
        mean_return = float(np.mean(returns_done)) if returns_done else float("nan")
        history.append({"update": update + 1, "env_steps": steps, "episodic_return": mean_return,
                        "clipfrac": float(np.mean(clipfracs)), "wall_s": time.perf_counter() - start})
        if first_good is None and returns_done and mean_return >= -250:
            first_good = steps
        if not args.json:
            print(f"update {update + 1:3d}  env steps {steps:7d}  return {mean_return:8.1f}  "
                  f"{time.perf_counter() - start:6.2f} s", flush=True)
    train_s = time.perf_counter() - start

    # deterministic evaluation: the mean action, one full episode per env from plain starts
    ev = paramix.VecEnv(args.env, args.eval_episodes, backend=args.backend)
    raw, _ = ev.reset(seed=args.seed + 1_000_003)
    done = np.zeros(args.eval_episodes, bool)
    returns = np.zeros(args.eval_episodes)
    while not done.all():
        mean, _ = actor.forward(obs_rms.normalize(raw))
        raw, _, term, trunc, info = ev.step((centre + half * np.clip(mean, -1, 1)).astype(np.float32))
        if "episode" in info:
            fresh = info["_episode"] & ~done
            returns[fresh] = info["episode"]["r"][fresh]
            done |= info["_episode"]
    return {
        "env": args.env,
        "backend": envs.backend,
        "adapter": envs.adapter,
        "envs": n,
        "steps_per_update": t_len,
        "updates": args.updates,
        "env_steps": steps,
        "seed": args.seed,
        "train_wall_s": round(train_s, 3),
        "first_env_steps_at_or_above_minus_250": first_good,
        "final_train_return": history[-1]["episodic_return"],
        "eval_episodes": args.eval_episodes,
        "eval_mean_return": float(returns.mean()),
        "eval_std_return": float(returns.std()),
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="pendulum")
    p.add_argument("--envs", type=int, default=256)
    p.add_argument("--steps", type=int, default=16, help="steps per env per update (T)")
    p.add_argument("--updates", type=int, default=48)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--gamma", type=float, default=0.9)
    p.add_argument("--gae-lambda", type=float, default=0.95)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--minibatches", type=int, default=8)
    p.add_argument("--clip", type=float, default=0.2)
    p.add_argument("--vf-coef", type=float, default=0.5)
    p.add_argument("--max-grad-norm", type=float, default=0.5)
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--backend", default="cpu", help="cpu (the pendulum's default, as in the Rust preset), wgpu or auto")
    p.add_argument("--quick", action="store_true", help="a short end-to-end run: 64 envs, 4 updates, 8 evaluation episodes")
    p.add_argument("--json", action="store_true", help="print one JSON line with the result")
    args = p.parse_args(argv)
    if args.quick:
        args.envs, args.updates, args.eval_episodes = 64, 4, 8
    result = train(args)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"deterministic return over {args.eval_episodes} episodes: "
              f"{result['eval_mean_return']:.1f} ± {result['eval_std_return']:.1f} after "
              f"{result['env_steps']} env steps, {result['train_wall_s']:.2f} s of training")
    return result


if __name__ == "__main__":
    main()
