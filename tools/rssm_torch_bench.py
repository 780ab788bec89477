"""PyTorch CPU reference for `cargo bench --workspace --bench rssm --
train_step`: the same world model and the same training step, timed the
same way (median of repeated calls). Issue 25 asks for the world model's
CPU path side by side with a PyTorch CPU implementation of it.

The model (as crates/mm-rssm, `RssmNet` and `cpu_train.rs`):
- encoder e(o): the 30x30 map -> three conv3x3 (pad 1) -> ReLU -> maxpool
  2x2 stages -> flatten, concatenated with symlog(state) (41 values) ->
  Linear to the embedding -> ReLU;
- recurrent core: x = SiLU(LN(Linear([z, a]))), gates = LN(Linear([x, h]),
  no bias), reset = sigmoid(g0), cand = tanh(reset * g1), update =
  sigmoid(g2 - 1), h' = update * cand + (1 - update) * h;
- prior MLP(h) and posterior MLP([h, e]) with one hidden layer, logits of
  `stoch` categoricals of `classes` classes, 1% unimix, one-hot samples
  with straight-through gradients;
- heads on [h, z], two hidden layers each: map (Bernoulli logit per cell,
  the MLP decoder), symlog state (squared error), reward (two-hot over 255
  bins in symlog space), continuation (Bernoulli);
- every hidden layer Linear -> LayerNorm -> SiLU (Dreamer V3);
- loss: prediction terms summed per step + 0.5 KL[sg(post) || prior] + 0.1
  KL[post || sg(prior)], KL summed over latents and clipped below at one
  free nat, averaged over the real steps; Adam (lr 1e-4, eps 1e-8) with
  each parameter tensor's gradient clipped to L2 norm 1000.

A window batch is `windows` windows of `length` transitions, i.e. length +
1 observations each; the posterior runs step by step, the prior and the
heads batched over all steps (as the Rust path does).

Run with `tools/bench-torch.sh rssm` (makes a venv with torch from PyPI).
"""

import argparse
import json
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

SIDE, STATE, ACTIONS, BINS = 30, 41, 2, 255


def symlog(x):
    return torch.sign(x) * torch.log1p(x.abs())


def head(i, hidden, o):
    layers, d = [], i
    for h in hidden:
        layers += [nn.Linear(d, h), nn.LayerNorm(h), nn.SiLU()]
        d = h
    layers.append(nn.Linear(d, o))
    return nn.Sequential(*layers)


class Encoder(nn.Module):
    def __init__(self, channels, out):
        super().__init__()
        c = [1] + list(channels)
        self.convs = nn.ModuleList(
            nn.Conv2d(c[i], c[i + 1], 3, padding=1) for i in range(3)
        )
        s = SIDE
        for _ in range(3):
            s //= 2
        self.fc = nn.Linear(s * s * c[3] + STATE, out)

    def forward(self, maps, states):
        x = maps.view(-1, 1, SIDE, SIDE)
        for conv in self.convs:
            x = F.max_pool2d(F.relu(conv(x)), 2)
        return F.relu(self.fc(torch.cat([x.flatten(1), symlog(states)], 1)))


class Rssm(nn.Module):
    def __init__(self, channels, embed, deter, stoch, classes, hidden):
        super().__init__()
        self.deter, self.stoch, self.classes = deter, stoch, classes
        sf = stoch * classes
        f = deter + sf
        self.encoder = Encoder(channels, embed)
        self.img_in = nn.Linear(sf + ACTIONS, hidden)
        self.img_in_norm = nn.LayerNorm(hidden)
        self.gru = nn.Linear(hidden + deter, 3 * deter, bias=False)
        self.gru_norm = nn.LayerNorm(3 * deter)
        self.prior = head(deter, [hidden], sf)
        self.post = head(deter + embed, [hidden], sf)
        self.map_dec = head(f, [hidden, hidden], SIDE * SIDE)
        self.state_dec = head(f, [hidden, hidden], STATE)
        self.reward_dec = head(f, [hidden, hidden], BINS)
        self.cont_dec = head(f, [hidden, hidden], 1)

    def probs(self, logits):
        p = logits.view(*logits.shape[:-1], self.stoch, self.classes).softmax(-1)
        return 0.99 * p + 0.01 / self.classes

    def sample(self, probs):
        idx = torch.multinomial(probs.reshape(-1, self.classes), 1)
        one = F.one_hot(idx.squeeze(-1), self.classes).float().view_as(probs)
        return (one + probs - probs.detach()).flatten(-2)

    def step(self, h, z, a):
        x = F.silu(self.img_in_norm(self.img_in(torch.cat([z, a], -1))))
        g = self.gru_norm(self.gru(torch.cat([x, h], -1)))
        d = self.deter
        reset = torch.sigmoid(g[:, :d])
        cand = torch.tanh(reset * g[:, d : 2 * d])
        update = torch.sigmoid(g[:, 2 * d :] - 1.0)
        return update * cand + (1 - update) * h

    def loss(self, maps, states, actions, twohot, cont):
        b, steps = maps.shape[:2]
        e = self.encoder(maps.flatten(0, 1), states.flatten(0, 1)).view(b, steps, -1)
        h = torch.zeros(b, self.deter)
        z = None
        hs, zs, posts = [], [], []
        for t in range(steps):
            if t > 0:
                h = self.step(h, z, actions[:, t - 1])
            p = self.probs(self.post(torch.cat([h, e[:, t]], -1)))
            z = self.sample(p)
            hs.append(h)
            zs.append(z)
            posts.append(p)
        h = torch.stack(hs, 1)
        feat = torch.cat([h, torch.stack(zs, 1)], -1)
        post = torch.stack(posts, 1)
        prior = self.probs(self.prior(h))

        def kl(p, q):
            return (p * (p.log() - q.log())).sum((-1, -2))

        dyn = kl(post.detach(), prior).clamp(min=1.0)
        rep = kl(post, prior.detach()).clamp(min=1.0)
        map_l = F.binary_cross_entropy_with_logits(
            self.map_dec(feat), maps, reduction="none"
        ).sum(-1)
        state_l = (self.state_dec(feat) - symlog(states)).pow(2).sum(-1)
        reward_l = -(twohot * self.reward_dec(feat).log_softmax(-1)).sum(-1)
        cont_l = F.binary_cross_entropy_with_logits(
            self.cont_dec(feat).squeeze(-1), cont, reduction="none"
        )
        per_step = map_l + state_l + reward_l + cont_l + 0.5 * dyn + 0.1 * rep
        return per_step.mean()


class Trainer:
    def __init__(self, model):
        self.model = model
        self.opt = torch.optim.Adam(model.parameters(), lr=1e-4, eps=1e-8)

    def step(self, batch):
        loss = self.model.loss(*batch)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        for p in self.model.parameters():
            torch.nn.utils.clip_grad_norm_([p], 1000.0)
        self.opt.step()
        return loss.item()


def batch(windows, length):
    steps = length + 1
    twohot = torch.zeros(windows, steps, BINS)
    idx = torch.randint(0, BINS - 1, (windows, steps, 1))
    w = torch.rand(windows, steps, 1)
    twohot.scatter_(-1, idx, 1 - w)
    twohot.scatter_(-1, idx + 1, w)
    return (
        (torch.rand(windows, steps, SIDE * SIDE) < 0.15).float(),
        torch.rand(windows, steps, STATE) * 2 - 1,
        torch.rand(windows, length, ACTIONS) * 2 - 1,
        twohot,
        torch.ones(windows, steps),
    )


def median_ms(f, reps, warmup=2):
    for _ in range(warmup):
        f()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


CASES = {
    # The CPU defaults (`RssmConfig::cpu_default`) with the MLP decoder:
    # the bench's `16x32/mlp/*`.
    "16x32/mlp": dict(channels=(16, 32, 32), embed=256, deter=256, stoch=16,
                      classes=16, hidden=256, windows=16),
    # The default profile's sizes: the bench's `profile-8x32/mlp/*`.
    "profile-8x32/mlp": dict(channels=(8, 16, 16), embed=128, deter=128,
                             stoch=16, classes=8, hidden=128, windows=8),
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--length", type=int, default=32)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    for name, c in CASES.items():
        c = dict(c)
        windows = c.pop("windows")
        trainer = Trainer(Rssm(**c))
        data = batch(windows, args.length)
        ms = median_ms(lambda: trainer.step(data), args.reps)
        print(json.dumps({
            "torch": torch.__version__, "threads": args.threads,
            "case": name, "train_step_ms": round(ms, 1),
        }), flush=True)


if __name__ == "__main__":
    main()
