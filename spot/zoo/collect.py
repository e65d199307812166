"""Collection shared by the zoo's recipes: policies that act the same on every machine and
D4RL's rollout of complete episodes."""
from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from spot.envs import env_info
from spot.errors import DatasetError

INFO_KEYS = ("infos/qpos", "infos/qvel", "infos/action_log_probs")

# policy(observation, rng) -> (action, log_probability)
Policy = Callable[[np.ndarray, np.random.Generator], tuple[np.ndarray, float]]


def uniform_random_policy(act_dim: int, max_action: float) -> Policy:
    log_prob = -act_dim * float(np.log(2 * max_action))

    def act(observation: np.ndarray, rng: np.random.Generator):
        return rng.uniform(-max_action, max_action, act_dim).astype(np.float32), log_prob

    return act


def rollout(env: gym.Env, policy: Policy, size: int, seed: int,
            progress: bool = True, description: str = "") -> dict[str, np.ndarray]:
    """``size`` rows of complete episodes in D4RL's layout (the last episode cut at ``size``).

    Episode i is reset with seed ``seed + i`` (Minari's convention); actions draw from
    ``numpy.random.default_rng(seed)``.
    """
    rng = np.random.default_rng(seed)
    data = env.unwrapped.data
    columns: dict[str, list] = {key: [] for key in (
        "observations", "next_observations", "actions", "rewards", "terminals", "timeouts",
        *INFO_KEYS)}
    rows = 0
    episode = 0
    with tqdm(total=size, desc=description, unit="step", disable=not progress,
              mininterval=1.0) as bar:
        while rows < size:
            observation, _ = env.reset(seed=seed + episode)
            episode_rows: dict[str, list] = {key: [] for key in columns}
            done = False
            while not done:
                action, log_prob = policy(observation, rng)
                qpos, qvel = data.qpos.copy(), data.qvel.copy()
                next_observation, reward, terminated, truncated, _ = env.step(action)
                # D4RL's collect_data: hitting the time limit is a timeout, not a terminal.
                values = (observation, next_observation, action, reward,
                          terminated and not truncated, truncated, qpos, qvel, log_prob)
                for key, value in zip(columns, values, strict=True):
                    episode_rows[key].append(value)
                observation = next_observation
                done = terminated or truncated
            for key in columns:
                columns[key].extend(episode_rows[key])
            added = len(episode_rows["rewards"])
            bar.update(min(added, size - rows))
            rows += added
            episode += 1
    dtypes = {"terminals": bool, "timeouts": bool}
    return {key: np.asarray(values[:size], dtype=dtypes.get(key, np.float32))
            for key, values in columns.items()}


class FixedOrderMLP:
    """A ReLU MLP's forward pass for one input, in float64, from elementwise IEEE operations
    in one fixed order: each product rounded once, each output's products summed as a binary
    tree over the inputs (padded with zeros to a power of two), then the bias.

    A BLAS library picks its kernels, and with them the order of its sums, by CPU (MKL has
    branches for AVX-512, AVX2 and other vendors' CPUs; OpenBLAS one per core type), so its
    float64 results differ in the last bits between machines, and a rollout's float32 action
    then rounds the other way every few million steps (measured: MKL's compatible branch moves
    these policies' outputs by up to 8e-12, about 0.1 to 2 changed actions per 1M-row file).
    Elementwise additions and multiplications round the same on every IEEE machine.
    """

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]]):
        self.layers = []
        for weight, bias in layers:  # weight (in, out)
            padded = np.zeros((1 << (len(weight) - 1).bit_length(), weight.shape[1]))
            padded[:len(weight)] = weight
            self.layers.append((padded, np.asarray(bias, dtype=np.float64)))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for i, (weight, bias) in enumerate(self.layers):
            inputs = np.zeros(len(weight))
            inputs[:len(x)] = x
            terms = weight * inputs[:, None]
            while len(terms) > 1:
                half = len(terms) // 2
                terms = terms[:half] + terms[half:]
            x = terms[0] + bias
            if i < len(self.layers) - 1:
                x = np.maximum(x, 0.0)
        return x


def _softplus(x: float) -> float:
    return max(x, 0.0) + math.log1p(math.exp(-abs(x)))


class SnapshotPolicy:
    """A SAC policy snapshot acting stochastically, its noise drawn from numpy's generator so a
    collection is a pure function of (snapshot, seed).

    Collection runs the network through `FixedOrderMLP` and the squashing through Python's
    math (the C library's exp, tanh and log, not numpy's vectorised ones, which differ by CPU
    in the last bit), and rounds only the action to float32: in a chaotic simulator one
    different bit changes every later step, so this is what lets any x86-64 machine with the
    same library versions regenerate a file bit for bit. ``batch_mode`` and ``batch_sample``
    (evaluations, not collection) use the torch network.
    """

    def __init__(self, path: Path, family: str, std_scale: float = 1.0):
        """``std_scale``: the policy's Gaussian std (before the tanh) multiplied by it, for
        a variant file (`split_variant`); 1 is the recipe's."""
        from spot.nets import MemberLinear
        from spot.sac import LOG_STD_MAX, LOG_STD_MIN, SACConfig, TanhGaussianActor

        self.info = env_info(family)
        with torch.random.fork_rng(devices=[]):  # initialisation must not move the caller's RNG
            self.actor = TanhGaussianActor(1, self.info.obs_dim, self.info.act_dim,
                                           self.info.max_action, SACConfig().hidden)
        self.actor.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
        self.actor.double().eval()
        self.network = FixedOrderMLP([
            (layer.weight[0].detach().numpy(), layer.bias[0, 0].detach().numpy())
            for layer in self.actor.net.net if isinstance(layer, MemberLinear)])
        self.log_std_bounds = LOG_STD_MIN, LOG_STD_MAX
        if std_scale <= 0:
            raise DatasetError(f"std_scale must be positive, got {std_scale}")
        self.log_std_shift = math.log(std_scale)

    def __call__(self, observation: np.ndarray, rng: np.random.Generator):
        output = self.network(np.asarray(observation, dtype=np.float64)).tolist()
        act_dim, max_action = self.info.act_dim, self.info.max_action
        noise = rng.standard_normal(act_dim).tolist()
        action = np.empty(act_dim, dtype=np.float32)
        log_prob = -act_dim * math.log(max_action)
        for i, (mean, log_std, z) in enumerate(zip(output[:act_dim], output[act_dim:], noise,
                                                   strict=True)):
            log_std = min(max(log_std, self.log_std_bounds[0]), self.log_std_bounds[1])
            log_std += self.log_std_shift
            u = mean + math.exp(log_std) * z
            action[i] = max_action * math.tanh(u)
            # log N(u; mean, std) - log |d tanh(u) / du|, as TanhGaussianActor.sample
            log_prob += (-0.5 * z * z - log_std - 0.5 * math.log(2 * math.pi)
                         - 2 * (math.log(2) - u - _softplus(-2 * u)))
        return action, log_prob

    def mode(self, observation: np.ndarray) -> np.ndarray:
        """The deterministic action (the tanh of the Gaussian's mean), through the same fixed
        order of operations as `__call__`."""
        output = self.network(np.asarray(observation, dtype=np.float64)).tolist()
        max_action = self.info.max_action
        return np.array([max_action * math.tanh(mean) for mean in output[:self.info.act_dim]],
                        dtype=np.float32)

    def batch_mode(self, observations: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            obs = torch.as_tensor(observations, dtype=torch.float64)
            return self.actor.mode(obs).float().numpy()

    def batch_sample(self, observations: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            obs = torch.as_tensor(observations, dtype=torch.float64)
            return self.actor.sample(obs)[0].float().numpy()
