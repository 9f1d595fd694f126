"""A CleanRL-style masked PPO in torch on ``VectorTrafficEnv`` (not part of CI; needs torch).

    pip install torch        # CPU wheels are enough
    python examples/torch_ppo_vector_env.py [--num_envs=1024] [--total_steps=2000000]
                                            [--lane_keep] [--config=default]

The policy sees the flat ``lc`` and ``lk`` inputs and picks the path and speed candidate with
two categorical heads whose logits are masked by ``action_masks()`` (so the env never sees an
invalid action). ``--lane_keep`` keeps the lane (path = the middle candidate, relative lane
actions) and trains on ``info["reward_lane_keep"]``: the lane-keep phase of ``train.py``, whose
printed "reward/decision" it can be compared with. Without it the reward is eq. 21 (what the env
returns). Bootstrapping at truncation uses ``info["final_obs"]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from torch import nn

from jaxplan.sim.gym_env import VectorTrafficEnv


def flat(obs) -> torch.Tensor:
    return torch.as_tensor(np.concatenate([obs["lc"], obs["lk"]], -1), dtype=torch.float32)


class Agent(nn.Module):
    def __init__(self, dim: int, num_path: int, num_speed: int, hidden: int = 128):
        super().__init__()
        self.body = nn.Sequential(nn.Linear(dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden))
        self.pi = nn.Linear(hidden, num_path + num_speed)
        self.v = nn.Sequential(nn.Linear(dim, hidden), nn.Tanh(), nn.Linear(hidden, 1))
        self.num_path = num_path

    def dists(self, x, masks):
        logits = self.pi(torch.tanh(self.body(x)))
        logits = logits.masked_fill(~masks, -1e9)
        p, s = logits[:, : self.num_path], logits[:, self.num_path :]
        return torch.distributions.Categorical(logits=p), torch.distributions.Categorical(logits=s)

    def value(self, x):
        return self.v(x).squeeze(-1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="default")
    ap.add_argument("--num_envs", type=int, default=1024)
    ap.add_argument("--num_steps", type=int, default=16)
    ap.add_argument("--total_steps", type=int, default=2_000_000)
    ap.add_argument("--lane_keep", action="store_true")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--gamma", type=float, default=0.9)
    args = ap.parse_args()

    env = VectorTrafficEnv(args.num_envs, args.config)
    obs, _ = env.reset(seed=0)
    num_path, num_speed = env.single_action_space.nvec
    agent = Agent(flat(obs).shape[-1], int(num_path), int(num_speed))
    opt = torch.optim.Adam(agent.parameters(), lr=args.lr)
    keep = (num_path - 1) // 2
    n, t_start, done_steps = args.num_envs, time.time(), 0
    while done_steps < args.total_steps:
        xs, acts, logps, rews, dones, boot, masks_all = [], [], [], [], [], [], []
        for _ in range(args.num_steps):
            x, masks = flat(obs), torch.as_tensor(env.action_masks())
            if args.lane_keep:  # only the middle path is allowed
                masks[:, :num_path] = False
                masks[:, keep] = True
            with torch.no_grad():
                dp, ds = agent.dists(x, masks)
                a = torch.stack([dp.sample(), ds.sample()], -1)
            obs, r, term, trunc, info = env.step(a.numpy())
            r = info["reward_lane_keep"] if args.lane_keep else r
            v_final = np.zeros(n, np.float32)
            if "final_obs" in info and np.any(trunc):  # bootstrap truncated episodes
                idx = np.flatnonzero(trunc)
                fo = {k: np.stack([info["final_obs"][e][k] for e in idx]) for k in ("lc", "lk")}
                with torch.no_grad():
                    v_final[idx] = agent.value(flat(fo)).numpy()
            xs.append(x), acts.append(a), masks_all.append(masks)
            logps.append(dp.log_prob(a[:, 0]) + ds.log_prob(a[:, 1]))
            rews.append(torch.as_tensor(r, dtype=torch.float32))
            dones.append(torch.as_tensor(term | trunc, dtype=torch.float32))
            boot.append(torch.as_tensor(v_final))
        with torch.no_grad():  # n-step returns, reverse loop
            ret = agent.value(flat(obs))
            returns = []
            for t in reversed(range(args.num_steps)):
                ret = rews[t] + args.gamma * ((1 - dones[t]) * ret + boot[t])
                returns.append(ret)
            returns = torch.stack(returns[::-1])
        x, a, m = torch.cat(xs), torch.cat(acts), torch.cat(masks_all)
        old_logp, ret = torch.cat(logps), returns.reshape(-1)
        with torch.no_grad():
            adv = ret - agent.value(x)
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        for _ in range(4):  # PPO epochs over the whole batch
            dp, ds = agent.dists(x, m)
            logp = dp.log_prob(a[:, 0]) + ds.log_prob(a[:, 1])
            v = agent.value(x)
            ratio = torch.exp(logp - old_logp)
            pg = -torch.min(ratio * adv, torch.clamp(ratio, 0.8, 1.2) * adv).mean()
            loss = pg + 0.5 * ((ret - v) ** 2).mean() - 0.01 * (dp.entropy() + ds.entropy()).mean()
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), 1.0)
            opt.step()
        done_steps += n * args.num_steps
        mean_r = torch.stack(rews).mean().item()
        print(
            f"{done_steps} decisions, {time.time() - t_start:.0f} s: reward/decision {mean_r:.3f}"
        )


if __name__ == "__main__":
    main()
