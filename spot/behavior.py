"""Behaviour models: a conditional VAE (BCQ's, as SPOT uses it) and a tanh-Gaussian.

Both are fitted to the dataset's (s, a) pairs before policy learning, frozen, and then supply
``neg_log_density(s, a)``: an estimate of -log pi_beta(a|s), differentiable in the action and
with no gradient into the model. BCQ, PLAS, BEAR and EMaQ reuse the VAE's ``decode`` and
``sample``.

VAE (SPOT's `vae.py`; specs/spot.md sections 2-3): encoder [s, a] -> 750 -> 750 -> (mu,
log sigma), log sigma clamped to [-4, 15]; decoder [s, z] -> 750 -> 750 -> max_action * tanh;
latent dimension 2 x action dimension; loss MSE(decode(s, z), a) + beta * KL, both means.

- ``elbo`` estimate, SPOT's default: with L samples z_l ~ q(z|s, a),
  mean_{l,j} (decode(s, z_l)_j - a_j)^2 + beta * mean_k KL_k. This is the negative ELBO of a
  Gaussian decoder with variance beta/4, scaled by beta/(2 d_a) and shifted: *not* nats, but the
  scale the released per-dataset lambdas were tuned on.
- ``iwae`` estimate: -(logsumexp_l w_l - log L), w_l = log N(a; decode(s, z_l), beta/4)
  + log N(z_l; 0, I) - log q(z_l|s, a). In nats; a tighter bound as L grows.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import Tensor, nn
from tqdm import tqdm

from spot.nets import MemberLinear, MemberMLP, adam
from spot.runs import atomic_torch_save, atomic_write_text, config_hash, make_once

LOG_2PI = math.log(2 * math.pi)


@dataclass
class BehaviorConfig:
    model: str = "vae"  # "vae" or "gaussian"
    hidden: tuple[int, ...] = (750, 750)
    steps: int = 100_000
    lr: float = 1e-3
    batch_size: int = 256
    beta: float = 0.5  # KL weight, in training and in the ELBO estimate


def _gaussian_log_prob(x: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """log N(x; mean, exp(log_std)^2 I), summed over the last dimension."""
    return (-0.5 * ((x - mean) / log_std.exp()).pow(2) - log_std - 0.5 * LOG_2PI).sum(-1)


class VAE(nn.Module):
    def __init__(self, members: int, obs_dim: int, act_dim: int, max_action: float,
                 config: BehaviorConfig):
        super().__init__()
        self.latent_dim = 2 * act_dim
        self.encoder = MemberMLP(members, obs_dim + act_dim, config.hidden[:-1],
                                 config.hidden[-1])
        self.encoder_relu = nn.ReLU()
        self.mean_head = MemberLinear(members, config.hidden[-1], self.latent_dim)
        self.log_std_head = MemberLinear(members, config.hidden[-1], self.latent_dim)
        self.decoder = MemberMLP(members, obs_dim + self.latent_dim, config.hidden, act_dim,
                                 output_activation=nn.Tanh())
        self.max_action = max_action
        self.beta = config.beta

    def encode(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        h = self.encoder_relu(self.encoder(torch.cat([obs, action], -1)))
        return self.mean_head(h), self.log_std_head(h).clamp(-4, 15)

    def decode(self, obs: Tensor, z: Tensor) -> Tensor:
        return self.max_action * self.decoder(torch.cat([obs, z], -1))

    def decode_pre_tanh(self, obs: Tensor, z: Tensor) -> Tensor:
        """The decoder's output before its tanh (BEAR compares actions there): decode(s, z) =
        max_action * tanh(decode_pre_tanh(s, z))."""
        return self.decoder.net[:-1](torch.cat([obs, z], -1))

    def _prior(self, obs: Tensor, n: int, latent_clip: float | None,
               generator: torch.Generator | None) -> tuple[Tensor, Tensor]:
        members, batch, _ = obs.shape
        z = torch.randn(members, batch * n, self.latent_dim, device=obs.device,
                        generator=generator)
        if latent_clip is not None:
            z = z.clamp(-latent_clip, latent_clip)
        return obs.repeat_interleave(n, dim=1), z

    def sample(self, obs: Tensor, n: int, latent_clip: float | None = 0.5,
               generator: torch.Generator | None = None) -> Tensor:
        """n actions per state from the prior, z clipped as in BCQ: (K, B, d) -> (K, B, n, d)."""
        members, batch, _ = obs.shape
        return self.decode(*self._prior(obs, n, latent_clip, generator)).view(
            members, batch, n, -1)

    def sample_pre_tanh(self, obs: Tensor, n: int, latent_clip: float | None = 0.5,
                        generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """As `sample`, and the decoder's pre-tanh outputs of the same draws: (actions, u),
        each (K, B, n, d)."""
        members, batch, _ = obs.shape
        u = self.decode_pre_tanh(*self._prior(obs, n, latent_clip, generator)).view(
            members, batch, n, -1)
        return self.max_action * torch.tanh(u), u

    @staticmethod
    def _kl(mean: Tensor, log_std: Tensor) -> Tensor:
        """KL(q || N(0, I)) averaged (not summed) over latent dimensions, per sample."""
        return -0.5 * (1 + 2 * log_std - mean.pow(2) - (2 * log_std).exp()).mean(-1)

    def loss(self, obs: Tensor, action: Tensor, generator: torch.Generator | None = None
             ) -> Tensor:
        """Training loss per member (K,): MSE + beta * KL, one reparameterised sample."""
        mean, log_std = self.encode(obs, action)
        z = mean + log_std.exp() * torch.randn(mean.shape, device=mean.device,
                                               generator=generator)
        reconstruction = (self.decode(obs, z) - action).pow(2).mean(dim=(1, 2))
        return reconstruction + self.beta * self._kl(mean, log_std).mean(dim=1)

    def _latents(self, obs: Tensor, action: Tensor, samples: int):
        """L reparameterised latents per (s, a): z (K, B, L, d_z), and the inputs repeated."""
        mean, log_std = self.encode(obs, action)
        noise = torch.randn(*mean.shape[:2], samples, mean.shape[-1], device=mean.device)
        z = mean.unsqueeze(2) + log_std.exp().unsqueeze(2) * noise
        repeated = obs.unsqueeze(2).expand(*obs.shape[:2], samples, obs.shape[-1])
        decoded = self.decode(repeated.flatten(1, 2), z.flatten(1, 2)).view(
            *z.shape[:3], action.shape[-1])
        return mean, log_std, z, decoded

    def elbo_neg_log_density(self, obs: Tensor, action: Tensor, samples: int = 1) -> Tensor:
        """SPOT's default penalty (K, B): mean squared error over L samples + beta * KL."""
        mean, log_std, _, decoded = self._latents(obs, action, samples)
        reconstruction = (decoded - action.unsqueeze(2)).pow(2).mean(dim=(2, 3))
        return reconstruction + self.beta * self._kl(mean, log_std)

    def iwae_neg_log_density(self, obs: Tensor, action: Tensor, samples: int = 10) -> Tensor:
        """Importance-weighted -log pi_beta(a|s) in nats (K, B), decoder std sqrt(beta/4)."""
        mean, log_std, z, decoded = self._latents(obs, action, samples)
        decoder_log_std = torch.full_like(decoded, 0.5 * math.log(self.beta / 4))
        log_weights = (_gaussian_log_prob(action.unsqueeze(2), decoded, decoder_log_std)
                       + _gaussian_log_prob(z, torch.zeros_like(z), torch.zeros_like(z))
                       - _gaussian_log_prob(z, mean.unsqueeze(2), log_std.unsqueeze(2)))
        return -(torch.logsumexp(log_weights, dim=2) - math.log(samples))


class TanhGaussianBehavior(nn.Module):
    """pi_beta(a|s) = tanh-squashed N(mean(s), std(s)), fitted by maximum likelihood; the
    ``gaussian`` ablation of Table 7. Its density is exact, in nats."""

    ACTION_EPS = 1e-5  # dataset actions on the boundary have no finite pre-image under tanh

    def __init__(self, members: int, obs_dim: int, act_dim: int, max_action: float,
                 config: BehaviorConfig):
        super().__init__()
        self.net = MemberMLP(members, obs_dim, config.hidden, 2 * act_dim)
        self.max_action = max_action

    def log_density(self, obs: Tensor, action: Tensor) -> Tensor:
        mean, log_std = self.net(obs).chunk(2, dim=-1)
        log_std = log_std.clamp(-20, 2)
        scaled = (action / self.max_action).clamp(-1 + self.ACTION_EPS, 1 - self.ACTION_EPS)
        u = torch.atanh(scaled)
        log_det = (2 * (math.log(2) - u - nn.functional.softplus(-2 * u))).sum(-1)
        return (_gaussian_log_prob(u, mean, log_std) - log_det
                - action.shape[-1] * math.log(self.max_action))

    def loss(self, obs: Tensor, action: Tensor, generator: torch.Generator | None = None
             ) -> Tensor:
        return -self.log_density(obs, action).mean(dim=1)

    def neg_log_density(self, obs: Tensor, action: Tensor, samples: int = 1) -> Tensor:
        return -self.log_density(obs, action)


def make_behavior_model(members: int, obs_dim: int, act_dim: int, max_action: float,
                        config: BehaviorConfig) -> nn.Module:
    models = {"vae": VAE, "gaussian": TanhGaussianBehavior}
    if config.model not in models:
        raise ValueError(f"unknown behaviour model {config.model!r}; known: {', '.join(models)}")
    return models[config.model](members, obs_dim, act_dim, max_action, config)


def behavior_cache_dir() -> Path:
    from spot.data.zoo import zoo_dir

    return zoo_dir() / "behavior_models"


def fit_behavior(model: nn.Module, observations: Tensor, actions: Tensor,
                 config: BehaviorConfig, seed: int, cache_key: dict,
                 progress: bool = True, checkpoint_every: int = 5000) -> nn.Module:
    """Train ``model`` (members share the data, each its own minibatches) or load it from the
    cache; return it frozen. The cache is keyed by a hash of ``cache_key`` (dataset, config,
    seeds); an interrupted fit resumes from its partial checkpoint. The fit draws all its
    randomness, the initial weights included, from its own generator seeded with ``seed``, so
    the model is the same whichever agent or variant asks for it first, and a run's result
    does not depend on whether its behaviour model came from the cache. Runs of one grid that
    need the same model at once (SPOT and its variants, in parallel workers) fit it once: the
    others wait.
    """
    # "init": models fitted before the weights came from the fit's generator were initialised
    # from the global one, after the agent's own networks; they keep their cache entries.
    cache_key = cache_key | {"init": "fit_generator"}
    digest = config_hash(cache_key)
    directory = behavior_cache_dir()
    final = make_once(directory / f"{digest}.pt",
                      lambda: _fit(model, observations, actions, config, seed, cache_key,
                                   progress, checkpoint_every, directory / digest))
    model.load_state_dict(torch.load(final, map_location=observations.device,
                                     weights_only=True))
    return model.requires_grad_(False).eval()


def fit_on_dataset(model: nn.Module, dataset, normalizer, config: BehaviorConfig,
                   normalize_states: bool, seeds: list[int], progress: bool = True) -> nn.Module:
    """`fit_behavior` on a dataset's (s, a), states as the agent sees them; the cache key names
    the data by content, so every algorithm asking for the same model on the same data (SPOT,
    EMaQ, a frozen-VAE BCQ) gets the one fitted model."""
    device = next(model.parameters()).device
    observations = torch.as_tensor(normalizer(dataset.observations), device=device)
    actions = torch.as_tensor(dataset.actions, device=device)
    digest = hashlib.sha256(dataset.observations.tobytes())
    digest.update(dataset.actions.tobytes())
    key = {"dataset": dataset.name, "rows": len(dataset), "view": dataset.view,
           "content": digest.hexdigest()[:16], "normalize_states": normalize_states,
           "behavior": asdict(config), "seeds": seeds, "device": device.type}
    model.requires_grad_(True)
    return fit_behavior(model, observations, actions, config, seeds[0], key, progress)


def _fit(model: nn.Module, observations: Tensor, actions: Tensor, config: BehaviorConfig,
         seed: int, cache_key: dict, progress: bool, checkpoint_every: int,
         stem: Path) -> None:
    final, partial = stem.with_suffix(".pt"), stem.with_suffix(".partial.pt")
    device = observations.device
    generator = torch.Generator(device=device).manual_seed(seed)
    optimizer = adam(model.parameters(), lr=config.lr)
    step, history = 0, []
    if partial.is_file():
        state = torch.load(partial, map_location=device, weights_only=False)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        generator.set_state(state["generator"].cpu())  # a state is a CPU tensor on any device
        step, history = state["step"], state.get("history", [])
    else:
        for module in model.modules():
            if isinstance(module, MemberLinear):
                module.reset_parameters(generator)
    members = next(model.parameters()).shape[0]
    loss_sum = torch.zeros(members, device=device)
    with tqdm(total=config.steps, initial=step, disable=not progress, unit="step",
              desc=f"behaviour {config.model}", mininterval=1.0, dynamic_ncols=True) as bar:
        while step < config.steps:
            indices = torch.randint(len(observations), (members, config.batch_size),
                                    device=device, generator=generator)
            loss = model.loss(observations[indices], actions[indices], generator)
            optimizer.zero_grad(set_to_none=True)
            loss.sum().backward()
            optimizer.step()
            loss_sum += loss.detach()
            step += 1
            bar.update(1)
            if step % checkpoint_every == 0 or step == config.steps:
                window = step - (history[-1][0] if history else 0)
                mean_loss = (loss_sum / window).tolist()
                history.append([step, mean_loss])
                bar.set_postfix(loss=f"{sum(mean_loss) / members:.4f}")
                loss_sum.zero_()
                atomic_torch_save(partial, {"model": model.state_dict(), "step": step,
                                            "optimizer": optimizer.state_dict(),
                                            "generator": generator.get_state(),
                                            "history": history})
    atomic_torch_save(final, model.state_dict())
    # The training loss per member, averaged since the previous checkpoint: how far the fit got.
    record = cache_key | {"loss_history": [{"step": s, "loss": loss} for s, loss in history]}
    atomic_write_text(stem.with_suffix(".json"), json.dumps(record, indent=2) + "\n")
    partial.unlink(missing_ok=True)
