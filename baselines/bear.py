"""BEAR (Kumar, Fu, Tucker and Levine, "Stabilizing Off-Policy Q-Learning via Bootstrapping Error
Reduction", NeurIPS 2019), as the rlkit code that produced D4RL's BEAR numbers runs it
(rail-berkeley/d4rl_evaluations, ``bear/``; specs/baselines.md section 5a).

A tanh-Gaussian policy pi, a twin critic with targets (no target policy) and a conditional VAE
behaviour model G, all trained on one minibatch per iteration, in this order:

1. G: one step of MSE(decode(s, z), a) + 0.5 KL, its own Adam (raw states, as the authors');
2. the critics: y = r + gamma (1 - d) max_{j <= 10} [0.75 min_i + 0.25 max_i] Q'_i(s', a'_j),
   a'_j ~ pi(.|s') (stochastic, the current policy), both Q_i regressed on y;
3. the policy: with n = 4 samples x_i of G (prior clipped to [-0.5, 0.5]) and y_i ~ pi(.|s),
   both compared *before* their tanh,

       MMD(s) = sqrt(mean_ij k(x_i, x_j) + mean_ij k(y_i, y_j) - 2 mean_ij k(x_i, y_j) + 1e-6)

   (all n x n pairs, the diagonal included), k(x, y) = exp(-sum_d |x_d - y_d| / (2 sigma))
   ("laplacian") or exp(-sum_d (x_d - y_d)^2 / (2 sigma)) ("gaussian", sigma not squared);
   the loss mean_s [-min_i Q_i(s, y_1) + alpha (MMD(s) - eps)], y_1 the first policy sample
   (reparameterised), without the -Q term for the first ``warmup_steps`` (40,000) steps;
4. the Lagrange multiplier: gradient ascent of log alpha on alpha (MMD - eps), the MMD of step
   3 (before the policy's step), then log alpha clamped to [-5, 10]: alpha grows while the
   policy's MMD to G exceeds eps;
5. a Polyak update of the critics' targets.

The action is the argmax of Q1 over ``eval_samples`` (100, as in the authors' D4RL runs; 10
in the paper's timing) samples of pi, drawn from the agent's own generator; ``explore`` is one
sample of pi. eps (the authors' ``target_mmd_thresh``) is the constraint knob: smaller is
tighter; the kernel and sigma also shape the constraint.

Settings are the authors' (``examples/bear_hdf5_d4rl.py`` and the trainer's class): widths
256-256 (policy, log-std clamped to [-5, 2]; critics), 750-750 (VAE, latent 2 x action dim),
Adam at 1e-4 (policy), 3e-4 (critics, VAE), 1e-3 (log alpha, from 0), batch 256, tau 5e-3,
rlkit's initialisation of the policy and the critics (hidden weights U(+-1/sqrt(fan)), fan
rlkit's ``fanin_init`` one, hidden biases 0.1, last layers U(+-1e-3) for the policy's heads and
U(+-3e-3) for the critics'; the VAE keeps torch's defaults, as there), eps = 0.05. The script's
kernel defaults (gaussian, sigma 50) hold where `BEARConfig.defaults_for` names none; it names
the D4RL README's: hopper and walker2d laplacian sigma 20, halfcheetah gaussian sigma 20.

Where this differs from the authors' code:

- The policy's -Q term is computed with the critics *after* their step this iteration. The
  authors' code builds it before the critics' optimisers step and back-propagates after, which
  modern torch refuses (an in-place RuntimeError, D4RL#57; specs/baselines.md section 10,
  pitfall 4): the code's order is the critic step, then the policy step, and so is this one's.
- One Adam over both critics for the authors' one per critic: Adam is per-parameter, the same.
- G's samples in the MMD carry no gradient. In the authors' code the policy loss's backward
  also reaches G's parameters, but those gradients are zeroed before G's next step, unused.
- Only the authors' "auto" mode (the Lagrange multiplier). Their fixed-alpha branch never calls
  the policy loss's backward, so the policy never trains there.
- The data are the suite's (d4rl.qlearning_dataset semantics: time-outs dropped, not_done =
  1 - terminal), not the script's shift-by-one loader with its 1000-step counter, and evaluation
  is the suite's (episodes), not 5000 environment steps per epoch.
- max_action multiplies the policy's and G's tanh (the authors hard-wire 1, D4RL's bound).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import Tensor

from baselines.common import (
    SamplingAgent,
    argmax_q1,
    check_widths,
    max_over_samples,
    repeat_states,
)
from spot.agents import Batch, register
from spot.behavior import VAE, BehaviorConfig
from spot.config import check_at_least, check_positive, check_unit
from spot.data import dataset_row
from spot.envs import family_of
from spot.nets import Critics, adam, rlkit_init, soft_update
from spot.sac import TanhGaussianActor
from spot.td3 import regress_critics

KERNELS = ("laplacian", "gaussian")
LOG_STD_BOUNDS = (-5.0, 2.0)  # the rlkit of BEAR's code (its SAC's is [-20, 2])
LOG_ALPHA_BOUNDS = (-5.0, 10.0)
POLICY_INIT_W, CRITIC_INIT_W = 1e-3, 3e-3

# The D4RL README's settings (the paper's runs); other families keep the script's defaults.
FAMILY_DEFAULTS = {
    "hopper": {"kernel": "laplacian", "mmd_sigma": 20.0},
    "walker2d": {"kernel": "laplacian", "mmd_sigma": 20.0},
    "halfcheetah": {"kernel": "gaussian", "mmd_sigma": 20.0},
}


@dataclass
class BEARConfig:
    eps: float = 0.05  # the MMD threshold (target_mmd_thresh), the constraint knob
    kernel: str = "gaussian"  # "laplacian" or "gaussian"; per dataset: defaults_for
    mmd_sigma: float = 50.0
    mmd_samples: int = 4  # samples of G and of pi per state in the MMD
    target_samples: int = 10  # policy samples per next state in the backup
    eval_samples: int = 100  # candidates per state when acting
    warmup_steps: int = 40_000  # MMD-only policy loss before this step
    latent_clip: float = 0.5  # G's prior samples clipped to [-latent_clip, latent_clip]
    lmbda: float = 0.75  # soft clipped double Q
    discount: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 1e-3
    hidden: tuple[int, ...] = (256, 256)
    batch_size: int = 256
    normalize_states: bool = False
    rlkit_init: bool = True  # rlkit's initialisation of the policy and the critics
    behavior_hidden: tuple[int, ...] = (750, 750)
    behavior_lr: float = 3e-4  # the VAE's Adam (trained jointly, on the RL minibatch)
    beta: float = 0.5  # KL weight

    def __post_init__(self):
        check_at_least(0, eps=self.eps, warmup_steps=self.warmup_steps, beta=self.beta)
        check_positive(mmd_sigma=self.mmd_sigma, latent_clip=self.latent_clip, tau=self.tau,
                       actor_lr=self.actor_lr, critic_lr=self.critic_lr,
                       alpha_lr=self.alpha_lr, behavior_lr=self.behavior_lr)
        check_unit(discount=self.discount, tau=self.tau, lmbda=self.lmbda)
        check_at_least(1, mmd_samples=self.mmd_samples, target_samples=self.target_samples,
                       eval_samples=self.eval_samples, batch_size=self.batch_size)
        if self.kernel not in KERNELS:
            raise ValueError(f"unknown kernel {self.kernel!r}; known: {', '.join(KERNELS)}")
        check_widths(self)

    @property
    def behavior(self) -> BehaviorConfig:
        """The VAE's settings as `spot.behavior` takes them (no fit: it trains jointly)."""
        return BehaviorConfig("vae", self.behavior_hidden, 0, self.behavior_lr,
                              self.batch_size, self.beta)

    @classmethod
    def defaults_for(cls, dataset: str) -> dict:
        """The D4RL README's kernel and sigma for the dataset's environment (hopper, walker2d:
        laplacian 20; halfcheetah: gaussian 20); none for others (the script's gaussian 50)."""
        return dict(FAMILY_DEFAULTS.get(family_of(dataset_row(dataset)), {}))


def mmd(x: Tensor, y: Tensor, kernel: str, sigma: float) -> Tensor:
    """BEAR's MMD estimate between sample sets x (..., n, d) and y (..., m, d): the square root
    of mean k(x_i, x_j) + mean k(y_i, y_j) - 2 mean k(x_i, y_j) + 1e-6, every mean over all
    pairs, i = j included; returns (...)."""

    def mean_k(a: Tensor, b: Tensor) -> Tensor:
        diff = a.unsqueeze(-2) - b.unsqueeze(-3)  # (..., n, m, d)
        distance = diff.abs().sum(-1) if kernel == "laplacian" else diff.pow(2).sum(-1)
        return (-distance / (2.0 * sigma)).exp().mean(dim=(-2, -1))

    return (mean_k(x, x) + mean_k(y, y) - 2.0 * mean_k(x, y) + 1e-6).sqrt()


@register("bear")
class BEAR(SamplingAgent):
    Config = BEARConfig
    STATE = ("actor", "critic", "critic_target", "actor_optimizer", "critic_optimizer",
             "alpha_optimizer", "vae", "vae_optimizer")
    TENSORS = ("log_alpha",)

    def __init__(self, config: BEARConfig, obs_dim: int, act_dim: int, max_action: float,
                 members: int = 1, device: str | torch.device = "cpu"):
        c = self.config = config
        self.actor = TanhGaussianActor(members, obs_dim, act_dim, max_action, c.hidden,
                                       log_std_bounds=LOG_STD_BOUNDS).to(device)
        self.critic = Critics(members, obs_dim, act_dim, 2, c.hidden).to(device)
        if c.rlkit_init:
            rlkit_init(self.actor.net, POLICY_INIT_W)
            rlkit_init(self.critic.net, CRITIC_INIT_W)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.vae = VAE(members, obs_dim, act_dim, max_action, c.behavior).to(device)
        self.log_alpha = torch.zeros(members, device=device, requires_grad=True)
        self.actor_optimizer = adam(self.actor.parameters(), lr=c.actor_lr)
        self.critic_optimizer = adam(self.critic.parameters(), lr=c.critic_lr)
        self.vae_optimizer = adam(self.vae.parameters(), lr=c.behavior_lr)
        self.alpha_optimizer = adam([self.log_alpha], lr=c.alpha_lr)
        self._make_act_generator(torch.device(device))

    def update(self, batch: Batch, step: int) -> dict[str, Tensor]:
        c = self.config
        obs = batch.observations
        members, size, _ = obs.shape
        n = c.mmd_samples
        vae_loss = self.vae.loss(obs, batch.actions)
        self.vae_optimizer.zero_grad(set_to_none=True)
        vae_loss.sum().backward()
        self.vae_optimizer.step()

        with torch.no_grad():
            states = repeat_states(batch.next_observations, c.target_samples)
            next_q = max_over_samples(self.critic_target, states,
                                      self.actor.draw(*self.actor(states))[0], c.lmbda,
                                      c.target_samples)
            target = batch.rewards + c.discount * batch.not_dones * next_q
            behavior_u = self.vae.sample_pre_tanh(obs, n, c.latent_clip)[1]
        actions, u = self.actor.draw(*self.actor(repeat_states(obs, n)))  # (K, B n, d)
        metrics = regress_critics(self.critic, self.critic_optimizer, batch, target)

        divergence = mmd(behavior_u, u.view(members, size, n, -1), c.kernel, c.mmd_sigma)
        alpha = self.log_alpha.detach().exp()
        actor_loss = alpha[:, None] * (divergence - c.eps)  # (K, B)
        if step >= c.warmup_steps:  # the critics after their step (module docstring)
            first = actions.view(members, size, n, -1)[:, :, 0]
            actor_loss = actor_loss - self.critic(obs, first).min(dim=1).values
        actor_loss = actor_loss.mean(dim=1)
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.sum().backward(inputs=list(self.actor.parameters()))
        self.actor_optimizer.step()

        # Ascent on alpha (MMD - eps): descent on its negative.
        alpha_loss = -(self.log_alpha.exp() * (divergence.detach() - c.eps).mean(dim=1))
        self.alpha_optimizer.zero_grad(set_to_none=True)
        alpha_loss.sum().backward()
        self.alpha_optimizer.step()
        with torch.no_grad():
            self.log_alpha.clamp_(*LOG_ALPHA_BOUNDS)
        soft_update(self.critic_target, self.critic, c.tau)
        # alpha: the multiplier this step's policy loss used (before the dual step)
        return metrics | {"vae_loss": vae_loss.detach(), "actor_loss": actor_loss.detach(),
                          "mmd": divergence.detach().mean(dim=1), "alpha": alpha}

    @torch.no_grad()
    def act(self, observations: Tensor) -> Tensor:
        """The argmax of Q1 over ``eval_samples`` samples of pi per state, drawn from the
        agent's generator (nothing from the training's stream)."""
        n = self.config.eval_samples
        states = repeat_states(observations, n)
        actions = self.actor.draw(*self.actor(states), generator=self.act_generator)[0]
        return argmax_q1(self.critic, states, actions, n)

    @torch.no_grad()
    def explore(self, observations: Tensor) -> Tensor:
        """One sample of pi per state."""
        return self.actor.draw(*self.actor(observations))[0]

    def policy_state_dict(self) -> dict:
        """What acting needs: the policy and the critic (Q1 ranks its samples)."""
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict()}
