"""PyTorch and numpy peers of benches/learn.rs, the same networks and the
same work per step, on CPU with the same thread count:

- one ELBO step of LV-Rep-C: prior and posterior MLPs (hidden 256, 256) to
  (mu, log sigma) of a 256-d Gaussian z, decoder trunk z -> 256 -> 256 with
  mean and reward heads and learned log-stds, Gaussian log-likelihoods,
  analytic KL, Adam;
- one LV-Rep SAC update (penalised bootstrap): phi(s,a) by closed-form
  random Fourier features (m = 256) of the frozen prior, r_hat from the
  frozen decoder's reward head at the prior mean, b = alpha ||phi L^-T||^2,
  twin critics w0 r_hat + w1.phi + MLP(phi) (256, 256, 1) with Polyak
  targets, tanh-Gaussian actor (256, 256), learned temperature, Adam;
- Sigma = sum phi phi^T over 1M rows of m = 256 in float64, accumulated from
  8192-row chunks (numpy).

Prints one JSON object. Usage: bench_learn.py THREADS STEPS
"""
import json
import math
import sys
import time

import numpy as np
import torch
from torch import nn

threads, steps = int(sys.argv[1]), int(sys.argv[2])
torch.set_num_threads(threads)
torch.manual_seed(0)
OBS, ACT, Z, M, H, B = 17, 6, 256, 256, 256, 256
LOG2PI = math.log(2 * math.pi)


def mlp(sizes, relu_last=False):
    layers = []
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i + 2 < len(sizes) or relu_last:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class Model(nn.Module):
    def __init__(self):
        super().__init__()
        self.prior = mlp([OBS + ACT, H, H, 2 * Z])
        self.posterior = mlp([2 * OBS + ACT, H, H, 2 * Z])
        self.trunk = mlp([Z, H, H], relu_last=True)
        self.mean = nn.Linear(H, OBS)
        self.reward = nn.Linear(H, 1)
        self.log_std = nn.Parameter(torch.zeros(OBS))
        self.reward_log_std = nn.Parameter(torch.zeros(1))


def gauss(head):
    mean, log_std = head.split(Z, dim=1)
    return mean, log_std.clamp(-10.0, 2.0)


def log_prob(x, mean, log_std):
    return (-0.5 * ((x - mean) / log_std.exp()) ** 2 - log_std - 0.5 * LOG2PI).sum(1)


def elbo_bench():
    model = Model()
    opt = torch.optim.Adam(model.parameters(), lr=3e-4, eps=1e-8)
    n = 256 * 50
    sa = torch.randn(n, OBS + ACT)
    delta = torch.randn(n, OBS)
    rew = torch.randn(n, 1)
    gen = torch.Generator().manual_seed(1)

    def step():
        idx = torch.randint(0, n, (B,), generator=gen)
        x, d, r = sa[idx], delta[idx], rew[idx]
        mp, lp = gauss(model.prior(x))
        mq, lq = gauss(model.posterior(torch.cat([x, d], 1)))
        z = mq + lq.exp() * torch.randn(B, Z, generator=gen)
        h = model.trunk(z)
        state_ll = log_prob(d, model.mean(h), model.log_std.clamp(-10, 2).unsqueeze(0))
        reward_ll = log_prob(r, model.reward(h), model.reward_log_std.clamp(-10, 2).unsqueeze(0))
        kl = (lp - lq + ((lq.exp() ** 2) + (mq - mp) ** 2) / (2 * (lp.exp() ** 2)) - 0.5).sum(1)
        loss = -(state_ll + reward_ll - kl).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return best_rate(step)


class Actor(nn.Module):
    def __init__(self):
        super().__init__()
        self.trunk = mlp([OBS, H, H], relu_last=True)
        self.mean = nn.Linear(H, ACT)
        self.log_std = nn.Linear(H, ACT)

    def sample(self, obs):
        h = self.trunk(obs)
        mean, log_std = self.mean(h), self.log_std(h).clamp(-20, 2)
        eps = torch.randn_like(mean)
        u = mean + log_std.exp() * eps
        logp = (-0.5 * eps ** 2 - log_std - 0.5 * LOG2PI).sum(1, keepdim=True)
        logp = logp - (2 * (math.log(2) - u - nn.functional.softplus(-2 * u))).sum(1, keepdim=True)
        return torch.tanh(u), logp


class Q(nn.Module):
    def __init__(self):
        super().__init__()
        self.w0 = nn.Linear(1, 1, bias=False)
        self.w1 = nn.Linear(M, 1, bias=False)
        self.mlp = mlp([M, H, H, 1])

    def forward(self, phi, r):
        return self.w0(r) + self.w1(phi) + self.mlp(phi)


def sac_bench():
    model = Model().requires_grad_(False)
    omega_t = torch.randn(Z, M)
    omega_sq_t = omega_t ** 2
    bias = torch.rand(1, M) * 2 * math.pi
    scale = math.sqrt(2.0 / M)
    inv_lt = torch.linalg.inv(torch.linalg.cholesky(torch.eye(M) * 50.0 + 0.0)).T.contiguous()

    def features(obs, act):
        mean, log_std = gauss(model.prior(torch.cat([obs, act], 1)))
        phase = mean @ omega_t + bias
        var = (2 * log_std).exp() @ omega_sq_t
        phi = scale * (-0.5 * var).exp() * torch.cos(phase)
        r_hat = model.reward(model.trunk(mean))
        return phi, r_hat

    def penalty(phi):
        return ((phi @ inv_lt) ** 2).sum(1, keepdim=True)

    actor, q1, q2 = Actor(), Q(), Q()
    t1, t2 = Q().requires_grad_(False), Q().requires_grad_(False)
    t1.load_state_dict(q1.state_dict())
    t2.load_state_dict(q2.state_dict())
    log_alpha = torch.zeros(1, requires_grad=True)
    a_opt = torch.optim.Adam(actor.parameters(), lr=3e-4, eps=1e-8)
    c_opt = torch.optim.Adam(list(q1.parameters()) + list(q2.parameters()), lr=3e-4, eps=1e-8)
    al_opt = torch.optim.Adam([log_alpha], lr=3e-4, eps=1e-8)
    n = 256 * 50
    obs_all, act_all = torch.randn(n, OBS), torch.rand(n, ACT) * 2 - 1
    rew_all, next_all = torch.randn(n, 1), torch.randn(n, OBS)
    done_all = torch.zeros(n, 1)
    gen = torch.Generator().manual_seed(2)

    def step():
        idx = torch.randint(0, n, (B,), generator=gen)
        obs, act, rew, nxt, nd = obs_all[idx], act_all[idx], rew_all[idx], next_all[idx], 1 - done_all[idx]
        alpha = log_alpha.exp().detach()
        with torch.no_grad():
            a2, lp2 = actor.sample(nxt)
            phi2, r2 = features(nxt, a2)
            v = torch.min(t1(phi2, r2), t2(phi2, r2)) - alpha * lp2 - penalty(phi2)
            phi, r_hat = features(obs, act)
            y = rew - penalty(phi) + 0.99 * nd * v
        c_loss = ((q1(phi, r_hat) - y) ** 2).mean() + ((q2(phi, r_hat) - y) ** 2).mean()
        c_opt.zero_grad(set_to_none=True)
        c_loss.backward()
        c_opt.step()
        a, lp = actor.sample(obs)
        phi_pi, r_pi = features(obs, a)
        q1.requires_grad_(False)
        q2.requires_grad_(False)
        a_loss = (alpha * lp - torch.min(q1(phi_pi, r_pi), q2(phi_pi, r_pi)) + penalty(phi_pi)).mean()
        a_opt.zero_grad(set_to_none=True)
        a_loss.backward()
        a_opt.step()
        q1.requires_grad_(True)
        q2.requires_grad_(True)
        al_loss = -(log_alpha * (lp.detach() - ACT)).mean()
        al_opt.zero_grad(set_to_none=True)
        al_loss.backward()
        al_opt.step()
        with torch.no_grad():
            for t, o in ((t1, q1), (t2, q2)):
                for pt, po in zip(t.parameters(), o.parameters()):
                    pt.mul_(0.995).add_(po, alpha=0.005)

    return best_rate(step)


def best_rate(step, rounds=3):
    for _ in range(10):
        step()
    best = 0.0
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        best = max(best, steps / (time.perf_counter() - t0))
    return best


def sigma_bench(rows=1_000_000, chunk=8192):
    rng = np.random.default_rng(0)
    block = rng.standard_normal((chunk, M))
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        s = np.zeros((M, M))
        done = 0
        while done < rows:
            k = min(chunk, rows - done)
            x = block[:k]
            s += x.T @ x
            done += k
        best = min(best, time.perf_counter() - t0)
    return best


print(json.dumps({
    "torch_version": torch.__version__,
    "numpy_version": np.__version__,
    "threads": threads,
    "elbo_steps_per_s": elbo_bench(),
    "sac_updates_per_s": sac_bench(),
    "sigma_seconds": sigma_bench(),
}))
