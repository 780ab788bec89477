"""PyTorch CPU reference for `cargo bench -p mm-sac`: the same networks and
the same SAC update, timed the same way (median of repeated calls).

Networks (as crates/mm-sac): a 30x30 map -> three conv3x3 (pad 1) -> ReLU ->
maxpool 2x2 stages -> flatten, concatenated with the 41-value state ->
Linear to 256 -> ReLU. The actor has its own encoder and an MLP 256-256-4
(mean, raw log-std); the twin critic shares one encoder pass between two
heads 258-256-256-1; a target critic; automatic entropy tuning.

One update, in mm-sac's order: target from the actor on o' and the target
critic; critic step; actor step on the updated critic's (detached)
features; temperature step; polyak blend.

Run with tools/bench-torch.sh (makes a venv with torch from PyPI).
"""

import argparse
import json
import math
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class Encoder(nn.Module):
    def __init__(self, channels, state_dim=41, side=30, out=256):
        super().__init__()
        c = [1] + list(channels)
        self.convs = nn.ModuleList(
            nn.Conv2d(c[i], c[i + 1], 3, padding=1) for i in range(3)
        )
        s = side
        for _ in range(3):
            s //= 2
        self.side = side
        self.fc = nn.Linear(s * s * c[3] + state_dim, out)

    def forward(self, maps, states):
        x = maps.view(-1, 1, self.side, self.side)
        for conv in self.convs:
            x = F.max_pool2d(F.relu(conv(x)), 2)
        return F.relu(self.fc(torch.cat([x.flatten(1), states], 1)))


def mlp(i, hidden, o):
    layers, d = [], i
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, o))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    def __init__(self, channels):
        super().__init__()
        self.encoder = Encoder(channels)
        self.head = mlp(256, [256, 256], 4)

    def forward(self, maps, states):
        return self.head(self.encoder(maps, states))


class Critic(nn.Module):
    def __init__(self, channels):
        super().__init__()
        self.encoder = Encoder(channels)
        self.q1 = mlp(258, [256, 256], 1)
        self.q2 = mlp(258, [256, 256], 1)

    def heads(self, features, actions):
        x = torch.cat([features, actions], 1)
        return self.q1(x), self.q2(x)


def squashed(head):
    mean, raw = head.chunk(2, 1)
    log_std = (torch.tanh(raw) + 1) * 0.5 * (LOG_STD_MAX - LOG_STD_MIN) + LOG_STD_MIN
    noise = torch.randn_like(mean)
    u = mean + log_std.exp() * noise
    a = torch.tanh(u)
    gauss = -0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
    jac = 2 * (math.log(2) - u - F.softplus(-2 * u))
    return a, (gauss - jac).sum(1, keepdim=True)


class Sac:
    def __init__(self, channels):
        self.actor = Actor(channels)
        self.critic = Critic(channels)
        self.target = Critic(channels)
        self.target.load_state_dict(self.critic.state_dict())
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.log_alpha = torch.zeros(1, requires_grad=True)
        self.opt_a = torch.optim.Adam(self.actor.parameters(), lr=1e-4)
        self.opt_c = torch.optim.Adam(self.critic.parameters(), lr=1e-4)
        self.opt_t = torch.optim.Adam([self.log_alpha], lr=1e-4)

    def update(self, b):
        o_m, o_s, a, r, n_m, n_s, d = b
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            a2, lp2 = squashed(self.actor(n_m, n_s))
            q1t, q2t = self.target.heads(self.target.encoder(n_m, n_s), a2)
            y = r + 0.99 * (1 - d) * (torch.min(q1t, q2t) - alpha * lp2)
        q1, q2 = self.critic.heads(self.critic.encoder(o_m, o_s), a)
        lc = 0.5 * (F.mse_loss(q1, y) + F.mse_loss(q2, y))
        self.opt_c.zero_grad(set_to_none=True)
        lc.backward()
        self.opt_c.step()
        with torch.no_grad():
            feat = self.critic.encoder(o_m, o_s)
        pi, lp = squashed(self.actor(o_m, o_s))
        q1, q2 = self.critic.heads(feat, pi)
        la = (alpha * lp - torch.min(q1, q2)).mean()
        self.opt_a.zero_grad(set_to_none=True)
        la.backward()
        self.opt_a.step()
        lt = -(self.log_alpha * (lp.detach() - 2.0)).mean()
        self.opt_t.zero_grad(set_to_none=True)
        lt.backward()
        self.opt_t.step()
        with torch.no_grad():
            for p, q in zip(self.target.parameters(), self.critic.parameters()):
                p.mul_(0.995).add_(q, alpha=0.005)

    @torch.no_grad()
    def act(self, maps, states):
        return squashed(self.actor(maps, states))[0]


def median_ms(f, reps, warmup=2):
    for _ in range(warmup):
        f()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    for name, channels in [("16_32_32", (16, 32, 32)), ("8_16_16", (8, 16, 16))]:
        sac = Sac(channels)
        n = 256
        batch = (
            (torch.rand(n, 900) < 0.2).float(),
            torch.rand(n, 41) - 0.5,
            torch.rand(n, 2) * 2 - 1,
            torch.rand(n, 1),
            (torch.rand(n, 900) < 0.2).float(),
            torch.rand(n, 41) - 0.5,
            torch.zeros(n, 1),
        )
        upd = median_ms(lambda: sac.update(batch), args.reps)
        m16, s16 = (torch.rand(16, 900) < 0.2).float(), torch.rand(16, 41) - 0.5
        act = median_ms(lambda: sac.act(m16, s16), args.reps * 10)
        print(json.dumps({
            "torch": torch.__version__, "threads": args.threads,
            "encoder": name, "update_batch256_ms": round(upd, 2),
            "act_16_envs_ms": round(act, 3),
        }), flush=True)


if __name__ == "__main__":
    main()
