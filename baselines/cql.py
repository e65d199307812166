"""CQL(H) (Kumar, Zhou, Tucker and Levine, "Conservative Q-Learning for Offline Reinforcement
Learning", NeurIPS 2020) on the suite's SAC, as the authors' D4RL code runs it
(aviralkumar2907/CQL, ``d4rl/rlkit/torch/sac/cql.py`` and ``examples/cql_mujoco_new.py``).

Per step, on one minibatch, in the authors' order:

1. the entropy temperature: one step of -log alpha (log pi(a|s) + target_entropy), a ~ pi(s);
2. the twin critic: y = r + gamma (1 - d) min_i Q'_i(s', a'), a' ~ pi(s') (no entropy term:
   the "deterministic backup"), plus for each Q_i the conservative penalty

       w * [ T logsumexp_j (Q_i(s, a_j) - log mu(a_j|s)) / T  -  Q_i(s, a_data) ]

   over N = 10 uniform actions (mu = U(-1, 1)^d), N actions from pi(s) and N from pi(s'), all
   evaluated at s, each corrected by its own log-density (CQL(H)'s importance-sampled
   log-sum-exp; ``importance_sampled = False`` is CQL(rho): the four sets, the data action
   among them, uncorrected);
3. the policy: E_s [alpha log pi(a|s) - min_i Q_i(s, a)], or for the first
   ``bc_steps`` (40k) E_s [alpha log pi(a|s) - log pi(a_data|s)], a behaviour-cloning warm-up;

then a Polyak update of the critics' targets. With ``lagrange_threshold`` set (AntMaze: 5), w
becomes alpha' (log alpha' by ascent on alpha' (penalty - threshold), alpha' clamped to
[0, 1e6]). Acting is the policy's mean action (rlkit's ``MakeDeterministic``).

The authors' settings for the D4RL locomotion runs: 256-256-256 for the policy and both critics
with rlkit's initialisation, policy (and temperature) lr 1e-4, critic lr 3e-4, batch 256, tau
5e-3, w = 5 (the README's "5.0 or 10.0", Lagrange off), T = 1, the policy's log-std clamped to
[-5, 2], raw states. AntMaze (`CQLConfig.defaults_for`): Lagrange on at 5 and the rewards
mapped to 4 (r - 0.5), as ``examples/cql_antmaze_new.py``.

Where this differs from the authors' code, on purpose:

- their policy loss is back-propagated after the critics' optimisers have stepped, through a
  graph built on the critics before the step, which PyTorch >= 1.5 refuses (the in-place error
  of rlkit's BEAR, specs/baselines.md pitfall 4). Here every gradient is taken before any
  step, so the policy's gradient is through the critics it was computed with;
- the N actions per state from pi(s) and pi(s') are drawn from one forward pass of the policy
  on each state (theirs runs it on N copies of the state): the same distribution, less work;
- log pi of an action uses the exact log |d tanh(u)/du| (theirs adds 1e-6 inside log(1 -
  tanh(u)^2)); the warm-up's data actions on the bounds get atanh(1 - 1e-6) either way. The
  two part only where |u| passes about 6: 0% of pi's draws on the zoo's hopper-medium
  states at 20k steps (0.02% past 5);
- the target critics start as copies of the critics (theirs are initialised apart; at tau
  5e-3, under 1% of their start is left after 1k steps), and the warm-up is ``bc_steps``
  steps (theirs counts 39,999 of its 40k).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from spot.agents import Batch, register
from spot.config import check_at_least, check_positive
from spot.data import dataset_row
from spot.envs import family_of
from spot.nets import rlkit_init, soft_update
from spot.sac import SAC, SACConfig

LAGRANGE_CLAMP = 1e6  # alpha' is clamped to [0, 1e6], as the authors' code


@dataclass
class CQLConfig(SACConfig):
    discount: float = 0.99
    tau: float = 5e-3
    actor_lr: float = 1e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 1e-4  # the temperature's Adam runs at the policy's rate
    hidden: tuple[int, ...] = (256, 256, 256)
    min_q_weight: float = 5.0  # w, the constraint knob (larger = more conservative)
    num_random: int = 10  # N actions per set in the log-sum-exp
    temperature: float = 1.0  # T
    importance_sampled: bool = True  # CQL(H) (min_q_version 3); False: CQL(rho), version 2
    deterministic_backup: bool = True  # no entropy term in the target
    lagrange_threshold: float | None = None  # set: w tuned by dual ascent to this gap
    bc_steps: int = 40_000  # the policy's behaviour-cloning warm-up (policy_eval_start)
    reward_scale: float = 1.0  # rewards become reward_scale * (r + reward_shift)
    reward_shift: float = 0.0
    rlkit_init: bool = True  # rlkit's Mlp initialisation, as the authors' networks

    def __post_init__(self):
        super().__post_init__()
        check_at_least(0, min_q_weight=self.min_q_weight, bc_steps=self.bc_steps)
        check_at_least(1, num_random=self.num_random)
        check_positive(temperature=self.temperature, reward_scale=self.reward_scale)

    @classmethod
    def defaults_for(cls, dataset: str) -> dict:
        """AntMaze: Lagrange on at 5 and rewards 4 (r - 0.5), as the authors' AntMaze script."""
        if family_of(dataset_row(dataset)) == "antmaze":
            return {"lagrange_threshold": 5.0, "reward_shift": -0.5, "reward_scale": 4.0}
        return {}


@register("cql")
class CQL(SAC):
    Config = CQLConfig
    LOG_STD_BOUNDS = (-5.0, 2.0)  # the rlkit of the authors' CQL code
    STATE = SAC.STATE + ("alpha_prime_optimizer",)
    TENSORS = SAC.TENSORS + ("log_alpha_prime",)

    def __init__(self, config: CQLConfig, obs_dim: int, act_dim: int, max_action: float,
                 members: int = 1, device: str | torch.device = "cpu"):
        super().__init__(config, obs_dim, act_dim, max_action, members, device)
        self.max_action = max_action
        if config.rlkit_init:
            rlkit_init(self.actor, last_bound=1e-3)  # TanhGaussianPolicy's init_w
            rlkit_init(self.critic, last_bound=3e-3)
            self.critic_target.load_state_dict(self.critic.state_dict())
        self.log_alpha_prime = torch.zeros(members, device=device, requires_grad=True)
        self.alpha_prime_optimizer = torch.optim.Adam([self.log_alpha_prime],
                                                      lr=config.critic_lr)
        # log mu(a|s) of the uniform actions, U(-max_action, max_action)^d
        self.uniform_log_density = -act_dim * math.log(2 * max_action)

    def _draw(self, mean: Tensor, log_std: Tensor, n: int) -> tuple[Tensor, Tensor]:
        """n actions per state from pi's Gaussian (mean, log-std (K, B, d)), their log pi:
        (K, B, n, d), (K, B, n)."""
        actions, u = self.actor.draw(mean, log_std, n)
        return actions, self.actor.squashed_log_prob(u, mean.unsqueeze(2), log_std.unsqueeze(2))

    def conservative_penalty(self, q_data: Tensor, q_sampled: Tensor,
                             log_densities: Tensor) -> Tensor:
        """w [T logsumexp((Q(s, a_j) - log mu_j) / T) - Q(s, a_data)], averaged over states,
        per member and critic (K, n): ``q_data`` (K, n, B), ``q_sampled`` (K, n, B, M) at the
        M sampled actions, ``log_densities`` (K, B, M) their densities (CQL(H)); CQL(rho) puts
        the data action among them and corrects nothing."""
        c = self.config
        if c.importance_sampled:
            logits = q_sampled - log_densities.unsqueeze(1)
        else:
            logits = torch.cat([q_sampled, q_data.unsqueeze(-1)], dim=-1)
        soft_max = c.temperature * torch.logsumexp(logits / c.temperature, dim=-1)
        return c.min_q_weight * (soft_max.mean(dim=2) - q_data.mean(dim=2))

    def update(self, batch: Batch, step: int) -> dict[str, Tensor]:
        c = self.config
        if c.reward_scale != 1.0 or c.reward_shift:
            batch = batch._replace(rewards=c.reward_scale * (batch.rewards + c.reward_shift))
        obs, n = batch.observations, c.num_random
        members, size, _ = obs.shape

        # 1. the temperature, on one reparameterised action of pi(s)
        mean, log_std = self.actor(obs)
        actions, u = self.actor.draw(mean, log_std)
        log_pi = self.actor.squashed_log_prob(u, mean, log_std)
        alpha_loss = -(self.log_alpha * (log_pi.detach() + self.target_entropy).mean(dim=1))
        self.alpha_optimizer.zero_grad(set_to_none=True)
        alpha_loss.sum().backward()
        self.alpha_optimizer.step()
        alpha = self.log_alpha.detach().exp().unsqueeze(1)  # (K, 1), after its step

        # 2. the critics: the backup and the penalty, from the networks before any step
        with torch.no_grad():
            next_mean, next_log_std = self.actor(batch.next_observations)
            next_actions, next_log_pi = self._draw(next_mean, next_log_std, n + 1)
            next_q = self.critic_target(batch.next_observations,
                                        next_actions[:, :, 0]).min(dim=1).values
            if not c.deterministic_backup:
                next_q = next_q - alpha * next_log_pi[:, :, 0]
            target = batch.rewards + c.discount * batch.not_dones * next_q
            current, current_log_pi = self._draw(mean.detach(), log_std.detach(), n)
            uniform = torch.empty_like(current).uniform_(-self.max_action, self.max_action)
            sampled = torch.cat([uniform, next_actions[:, :, 1:], current], dim=2)
            log_densities = torch.cat([torch.full_like(current_log_pi,
                                                       self.uniform_log_density),
                                       next_log_pi[:, :, 1:], current_log_pi], dim=2)
        # the data action and the 3N sampled ones, all at s, in one pass of both critics
        every = torch.cat([batch.actions.unsqueeze(2), sampled], dim=2)
        states = obs.unsqueeze(2).expand(members, size, every.shape[2], obs.shape[-1])
        q = self.critic(states.flatten(1, 2), every.flatten(1, 2)).view(
            members, -1, size, every.shape[2])  # (K, n critics, B, 1 + 3N)
        q_data = q[..., 0]
        penalty = self.conservative_penalty(q_data, q[..., 1:], log_densities)
        metrics = {}
        if c.lagrange_threshold is not None:
            alpha_prime = self.log_alpha_prime.exp().clamp(0.0, LAGRANGE_CLAMP)
            gap = penalty.detach() - c.lagrange_threshold
            alpha_prime_loss = -0.5 * (alpha_prime.unsqueeze(1) * gap).sum(dim=1)
            self.alpha_prime_optimizer.zero_grad(set_to_none=True)
            alpha_prime_loss.sum().backward()
            self.alpha_prime_optimizer.step()
            penalty = alpha_prime.detach().unsqueeze(1) * (penalty - c.lagrange_threshold)
            metrics["alpha_prime"] = alpha_prime.detach()
        bellman = (q_data - target.unsqueeze(1)).pow(2).mean(dim=2)  # (K, n critics)
        critic_loss = (bellman + penalty).sum(dim=1)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.sum().backward(inputs=list(self.critic.parameters()))

        # 3. the policy, through the critics as they were before their step
        if step < c.bc_steps:
            fit = self.actor.log_prob(obs, batch.actions, mean_bound=9.0)
        else:
            fit = self.critic(obs, actions).min(dim=1).values
        actor_loss = (alpha * log_pi - fit).mean(dim=1)
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.sum().backward(inputs=list(self.actor.parameters()))
        self.critic_optimizer.step()
        self.actor_optimizer.step()
        soft_update(self.critic_target, self.critic, c.tau)
        return metrics | {
            "critic_loss": critic_loss.detach(), "q_mean": q_data[:, 0].detach().mean(dim=1),
            "cql_penalty": penalty.detach().mean(dim=1), "actor_loss": actor_loss.detach(),
            "alpha": alpha[:, 0], "entropy": -log_pi.detach().mean(dim=1)}

