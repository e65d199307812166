"""SPOT: Supported Policy Optimization (Wu et al., NeurIPS 2022).

TD3 whose actor also minimises an estimate of the negative log behaviour density of its own
action (paper Eq. 8, with Q normalisation):

    L_actor = - mean_s Q1(s, pi(s)) / mean_s |Q1(s, pi(s))|  +  lambda * mean_s n(s, pi(s)),
    n(s, a) ~= -log pi_beta(a|s)      (frozen behaviour model, gradient only through a)

The behaviour model (a VAE by default) is fitted first and cached. Table 7's ablations are
values of ``variant``:

- ``gaussian``: a tanh-Gaussian behaviour model supplies n: its exact -log density in nats,
  multiplied by beta / (2 d_a) (``gaussian_units="elbo"``), the factor between nats and SPOT's
  scaled ELBO, so that the released lambdas mean the same constraint for both models (the
  ablation is not in the released code; ``gaussian_units="nats"`` leaves the nats as they are);
- ``no_qnorm``: the actor loss without the division by mean |Q1|;
- ``stochastic`` / ``stochastic_entropy``: SAC as the base learner (tanh-Gaussian actor, actor
  and critic target updated every step, no target actor, the actor's objective on min(Q1, Q2)
  as in SAC), n on sampled actions, no entropy in the critic's backup; ``stochastic_entropy``
  adds alpha * log pi(a|s) to the actor loss with SAC's automatic temperature (the term is
  added to the Q-normalised objective as it is: the temperature adapts to that scale, towards
  SAC's target entropy -dim(A)). The actor keeps SPOT's dropout (0.1 on Gym-MuJoCo) in its
  loss and in the next action it samples for the backup, off at action selection, as the
  deterministic actor does. These variants are not in the released code either; the choices
  here are SAC's.

Where the authors' code differs from the paper, this follows the code:

- Actor dropout (0.1 on Gym-MuJoCo) is active in the target actor inside the TD target and in
  the actor during its own loss; only action selection runs without it.
- The default penalty is SPOT's scaled negative ELBO (see `spot.behavior`), not nats: the
  released per-dataset lambdas assume that scale.
- Offline runs are stopped as diverged when |mean Q1| on the batch's data actions, averaged
  over a log window, exceeds 1e4; the authors' code exits when one actor batch's mean
  Q1(s, pi(s)) does.
- AntMaze rewards are shifted by ``reward_shift`` = -1 (the authors' r - 1: 0 at the goal, -1
  elsewhere), offline and during fine-tuning alike.

Online fine-tuning decays lambda linearly: lambda_t = lambda * max(lam_end, 1 - t / T), reaching
``lam_end`` x lambda at ``(1 - lam_end) T`` steps (``lam_decay_steps`` = T).
"""
from __future__ import annotations

import copy
import csv
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from spot.agents import Batch, CheckpointedAgent, register
from spot.behavior import BehaviorConfig, fit_on_dataset, make_behavior_model
from spot.config import check_at_least, check_positive, check_unit
from spot.data import dataset_row
from spot.envs import family_of
from spot.nets import (
    Critics,
    DeterministicActor,
    adam,
    check_compile_mode,
    compile_calls,
    soft_update,
)
from spot.paths import REPRODUCTIONS
from spot.sac import TanhGaussianActor
from spot.td3 import critic_update, smoothed_target_actions

VARIANTS = ("spot", "gaussian", "no_qnorm", "stochastic", "stochastic_entropy")
BEST_LAMBDA_CSV = REPRODUCTIONS / "paper" / "spot_best_lambda.csv"


@dataclass
class SPOTConfig:
    lam: float = 0.1
    variant: str = "spot"
    density: str = "elbo"  # "elbo" (SPOT's default) or "iwae"
    num_samples: int = 1  # L, samples of the density estimate
    discount: float = 0.99
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_freq: int = 2
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4  # stochastic_entropy only
    hidden: tuple[int, ...] = (256, 256)
    actor_dropout: float = 0.1
    actor_init_w: float | None = None
    critic_init_w: float | None = None
    batch_size: int = 256
    normalize_states: bool = True
    divergence_q: float = 1e4
    reward_shift: float = 0.0  # added to every reward before the backup (AntMaze: -1)
    gaussian_units: str = "elbo"  # gaussian variant: "elbo" (nats x beta / (2 d_a)) or "nats"
    lam_decay_steps: int | None = None  # online fine-tuning: T of the linear decay
    lam_end: float = 0.2
    exploration_noise: float = 0.1  # online: N(0, (0.1 max_action)^2) on the actor's action
    behavior_model: str = "vae"
    behavior_hidden: tuple[int, ...] = (750, 750)
    behavior_steps: int = 100_000
    behavior_lr: float = 1e-3
    behavior_batch_size: int = 256
    beta: float = 0.5
    compile: bool = False  # torch.compile the networks (opt-in; docs/performance.md)
    compile_mode: str = "default"  # torch.compile's mode; "reduce-overhead": CUDA graphs

    def __post_init__(self):
        check_compile_mode(self.compile_mode)
        check_at_least(0, lam=self.lam, policy_noise=self.policy_noise,
                       noise_clip=self.noise_clip, exploration_noise=self.exploration_noise,
                       beta=self.beta, lam_end=self.lam_end)
        check_positive(actor_lr=self.actor_lr, critic_lr=self.critic_lr, alpha_lr=self.alpha_lr,
                       behavior_lr=self.behavior_lr, tau=self.tau, divergence_q=self.divergence_q)
        check_unit(discount=self.discount, tau=self.tau, actor_dropout=self.actor_dropout,
                   lam_end=self.lam_end)
        check_at_least(1, num_samples=self.num_samples, policy_freq=self.policy_freq,
                       batch_size=self.batch_size, behavior_steps=self.behavior_steps,
                       behavior_batch_size=self.behavior_batch_size)
        if self.lam_decay_steps is not None:
            check_at_least(1, lam_decay_steps=self.lam_decay_steps)
        if self.density not in ("elbo", "iwae"):
            raise ValueError(f"unknown density {self.density!r}; known: elbo, iwae")
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown SPOT variant {self.variant!r}; known: {', '.join(VARIANTS)}")
        if self.variant == "gaussian":
            self.behavior_model = "gaussian"
        if self.gaussian_units not in ("elbo", "nats"):
            raise ValueError(f"unknown gaussian_units {self.gaussian_units!r}; known: elbo, nats")

    @property
    def stochastic(self) -> bool:
        return self.variant.startswith("stochastic")

    @property
    def behavior(self) -> BehaviorConfig:
        return BehaviorConfig(self.behavior_model, self.behavior_hidden, self.behavior_steps,
                              self.behavior_lr, self.behavior_batch_size, self.beta)

    prefits_behavior = True  # the behaviour model is fitted before the gradient steps

    @classmethod
    def defaults_for(cls, dataset: str) -> dict:
        """The released config's settings for a dataset (an id, a file's path, a Minari
        dataset, see `spot.data.dataset_row`): its lambda, and the AntMaze ones."""
        key = dataset_row(dataset)
        with open(BEST_LAMBDA_CSV) as handle:
            best = {dataset_row(row["dataset"]): float(row["lambda"])
                    for row in csv.DictReader(handle)}
        defaults = {"lam": best[key]} if key in best else {}
        if family_of(key) == "antmaze":
            defaults |= {"actor_lr": 1e-4, "actor_dropout": 0.0, "actor_init_w": 1e-3,
                         "critic_init_w": 3e-3, "normalize_states": False,
                         "reward_shift": -1.0}
        return defaults

    @classmethod
    def finetune_defaults_for(cls, dataset: str) -> dict:
        """The authors' online fine-tuning settings beyond the offline run's: discount 0.995
        on the large mazes (their fine-tuning configs; offline every dataset has 0.99)."""
        return {"discount": 0.995} if dataset_row(dataset).startswith("antmaze-large") else {}


def _init_head(module: nn.Module, bound: float | None) -> None:
    """U(-bound, bound) for the last layer's weight and bias (SPOT's AntMaze head init)."""
    if bound is None:
        return
    last = [m for m in module.modules() if hasattr(m, "weight")][-1]
    nn.init.uniform_(last.weight, -bound, bound)
    nn.init.uniform_(last.bias, -bound, bound)


@register("spot")
class SPOT(CheckpointedAgent):
    Config = SPOTConfig
    STATE = ("actor", "critic", "actor_target", "critic_target", "actor_optimizer",
             "critic_optimizer", "alpha_optimizer", "behavior")
    TENSORS = ("log_alpha",)

    def __init__(self, config: SPOTConfig, obs_dim: int, act_dim: int, max_action: float,
                 members: int = 1, device: str | torch.device = "cpu"):
        self.config = config
        self.max_action = max_action
        self.act_dim = act_dim
        self.device = torch.device(device)
        c = config
        if c.stochastic:
            self.actor = TanhGaussianActor(members, obs_dim, act_dim, max_action, c.hidden,
                                           c.actor_dropout).to(device)
        else:
            self.actor = DeterministicActor(members, obs_dim, act_dim, max_action, c.hidden,
                                            c.actor_dropout).to(device)
        self.critic = Critics(members, obs_dim, act_dim, 2, c.hidden).to(device)
        _init_head(self.actor, c.actor_init_w)
        _init_head(self.critic, c.critic_init_w)
        # The target actor stays in train mode: dropout is active in the TD target (authors' code).
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_optimizer = adam(self.actor.parameters(), lr=c.actor_lr)
        self.critic_optimizer = adam(self.critic.parameters(), lr=c.critic_lr)
        self.log_alpha = torch.zeros(members, device=device, requires_grad=True)
        self.alpha_optimizer = adam([self.log_alpha], lr=c.alpha_lr)
        self.target_entropy = -float(act_dim)
        self.behavior = make_behavior_model(members, obs_dim, act_dim, max_action,
                                            c.behavior).to(device)
        self.behavior.requires_grad_(False)
        if c.compile:
            mode = c.compile_mode
            compile_calls(self, "actor", "actor_target", "critic", "critic_target", mode=mode)
            compile_calls(self.critic, "q1", mode=mode)
            compile_calls(self.behavior, *(("neg_log_density",) if c.behavior_model == "gaussian"
                                           else ("elbo_neg_log_density", "iwae_neg_log_density")),
                          mode=mode)

    # ---- behaviour model -------------------------------------------------------------------

    def pretrain(self, dataset, normalizer, seeds: list[int], progress: bool = True) -> None:
        """Fit (or load from the cache) the frozen behaviour model on the dataset's (s, a)."""
        c = self.config
        fit_on_dataset(self.behavior, dataset, normalizer, c.behavior, c.normalize_states, seeds,
                       progress)

    def neg_log_density(self, obs: Tensor, action: Tensor) -> Tensor:
        """-log pi_beta(a|s) estimate per member and sample, (K, B); gradient only into a.
        Always in float32, also inside a bf16 update: the penalty's scale is the point."""
        c = self.config
        with torch.autocast(obs.device.type, enabled=False):
            obs, action = obs.float(), action.float()
            if c.behavior_model == "gaussian":
                nats = self.behavior.neg_log_density(obs, action)
                return nats * (c.beta / (2 * self.act_dim)) if c.gaussian_units == "elbo" else nats
            if c.density == "iwae":
                return self.behavior.iwae_neg_log_density(obs, action, c.num_samples)
            return self.behavior.elbo_neg_log_density(obs, action, c.num_samples)

    def lam_at(self, step: int) -> float:
        c = self.config
        if c.lam_decay_steps is None:
            return c.lam
        return c.lam * max(c.lam_end, 1.0 - step / c.lam_decay_steps)

    # ---- updates ---------------------------------------------------------------------------

    def _critic_step(self, batch: Batch, next_actions: Tensor) -> dict[str, Tensor]:
        return critic_update(self.critic, self.critic_target, self.critic_optimizer, batch,
                             next_actions, self.config.discount)

    def actor_loss(self, q: Tensor, neg_log_density: Tensor, lam: float) -> Tensor:
        """Per member (K,): -mean Q / mean|Q| (detached; off for ``no_qnorm``) + lam * mean n."""
        q_term = q.mean(dim=1)
        if self.config.variant != "no_qnorm":
            q_term = q_term / q.abs().mean(dim=1).detach()
        return -q_term + lam * neg_log_density.mean(dim=1)

    def _dropout(self, on: bool) -> None:
        """The actor's dropout on for updates, off for acting, switched only when it changes:
        a module's train() and eval() walk every submodule, which at batch 1 took half of an
        action's time when acting switched twice per call."""
        if self.actor.training != on:
            self.actor.train(on)

    def update(self, batch: Batch, step: int) -> dict[str, Tensor]:
        self._dropout(True)
        if self.config.reward_shift:
            batch = batch._replace(rewards=batch.rewards + self.config.reward_shift)
        if self.config.stochastic:
            return self._update_stochastic(batch, step)
        c = self.config
        next_actions = smoothed_target_actions(self.actor_target, batch.next_observations,
                                               batch.actions, c.policy_noise, c.noise_clip,
                                               self.max_action)
        metrics = self._critic_step(batch, next_actions)
        if (step + 1) % c.policy_freq == 0:
            pi = self.actor(batch.observations)
            q = self.critic.q1(batch.observations, pi)
            penalty = self.neg_log_density(batch.observations, pi)
            loss = self.actor_loss(q, penalty, self.lam_at(step))
            self.actor_optimizer.zero_grad(set_to_none=True)
            loss.sum().backward(inputs=list(self.actor.parameters()))
            self.actor_optimizer.step()
            soft_update(self.critic_target, self.critic, c.tau)
            soft_update(self.actor_target, self.actor, c.tau)
            metrics |= {"actor_loss": loss.detach(), "penalty": penalty.detach().mean(dim=1)}
        return metrics

    def _update_stochastic(self, batch: Batch, step: int) -> dict[str, Tensor]:
        c = self.config
        with torch.no_grad():
            next_actions, _ = self.actor.sample(batch.next_observations)
        metrics = self._critic_step(batch, next_actions)  # no entropy in the backup
        actions, log_prob = self.actor.sample(batch.observations)
        q = self.critic(batch.observations, actions).min(dim=1).values
        penalty = self.neg_log_density(batch.observations, actions)
        loss = self.actor_loss(q, penalty, self.lam_at(step))
        if c.variant == "stochastic_entropy":
            alpha = self.log_alpha.detach().exp()
            loss = loss + alpha * log_prob.mean(dim=1)
            alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy).mean(1))
            self.alpha_optimizer.zero_grad(set_to_none=True)
            alpha_loss.sum().backward()
            self.alpha_optimizer.step()
            metrics["alpha"] = alpha
        self.actor_optimizer.zero_grad(set_to_none=True)
        loss.sum().backward(inputs=list(self.actor.parameters()))
        self.actor_optimizer.step()
        soft_update(self.critic_target, self.critic, c.tau)
        return metrics | {"actor_loss": loss.detach(), "penalty": penalty.detach().mean(dim=1),
                          "entropy": -log_prob.detach().mean(dim=1)}

    # ---- acting ----------------------------------------------------------------------------

    @torch.no_grad()
    def act(self, observations: Tensor) -> Tensor:
        """Deterministic action, dropout off."""
        self._dropout(False)
        return self.actor.mode(observations) if self.config.stochastic else self.actor(
            observations)

    @torch.no_grad()
    def explore(self, observations: Tensor) -> Tensor:
        """Online: the actor's action plus N(0, (0.1 max_action)^2), clipped to the bounds."""
        if self.config.stochastic:
            self._dropout(False)
            return self.actor.sample(observations)[0]
        noise = torch.randn(*observations.shape[:-1], self.act_dim, device=observations.device)
        return (self.act(observations) + self.config.exploration_noise * self.max_action
                * noise).clamp(-self.max_action, self.max_action)
