"""Networks with a leading member axis: K independent learners in one set of tensors.

Every layer holds weights of shape (K, in, out) and maps inputs (K, B, in) -> (K, B, out) with
one batched matrix multiply, so K seeds (or K values of a hyperparameter) train in one process.
Member k's parameters only ever see member k's inputs; with a loss that sums the members' losses
and an element-wise optimiser (Adam), the members are K independent learners. K = 1 is the
ordinary case.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from spot.config import COMPILE_MODES


class MemberLinear(nn.Module):
    """K independent affine maps, initialised like ``nn.Linear`` (U(+-1/sqrt(in)))."""

    def __init__(self, members: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(members, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        bound = 1.0 / math.sqrt(self.weight.shape[1])
        nn.init.uniform_(self.weight, -bound, bound, generator=generator)
        nn.init.uniform_(self.bias, -bound, bound, generator=generator)

    def forward(self, x: Tensor) -> Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class Dropout(nn.Module):
    """Inverted dropout with a cheaper mask: each 64-bit draw of torch's generator gives four
    16-bit uniforms, so a mask costs a quarter of the draws of ``nn.Dropout`` (whose per-element
    draws take a tenth of a SPOT step on the CPU). The drop probability is quantised to
    round(65536 p) / 65536 (0.1 -> 0.1000061) and the kept units are scaled by the inverse of
    the quantised keep probability, so the expectation is exact."""

    def __init__(self, p: float):
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout probability must be in [0, 1), got {p}")
        self.threshold = round(p * 65536) - 32768  # int16 draws below it are dropped
        self.scale = 65536 / (65536 - round(p * 65536))

    def forward(self, x: Tensor) -> Tensor:
        if not self.training or self.threshold == -32768:
            return x
        words = -(-x.numel() // 4)
        bits = torch.empty(words, dtype=torch.int64, device=x.device).random_(-2**63, 2**63 - 1)
        keep = bits.view(torch.int16)[:x.numel()].view(x.shape) >= self.threshold
        return x * (keep * self.scale).to(x.dtype)


class MemberMLP(nn.Module):
    """ReLU MLP over the member axis: (K, B, in) -> (K, B, out).

    ``dropout`` is applied after every hidden activation, with masks drawn independently for
    every member and sample.
    """

    def __init__(self, members: int, in_features: int, hidden: Sequence[int], out_features: int,
                 dropout: float = 0.0, output_activation: nn.Module | None = None):
        super().__init__()
        layers: list[nn.Module] = []
        width = in_features
        for size in hidden:
            layers += [MemberLinear(members, width, size), nn.ReLU()]
            if dropout > 0:
                layers.append(Dropout(dropout))
            width = size
        layers.append(MemberLinear(members, width, out_features))
        if output_activation is not None:
            layers.append(output_activation)
        self.net = nn.Sequential(*layers)
        self.members = members

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class DeterministicActor(nn.Module):
    """a = max_action * tanh(MLP(s)), per member."""

    def __init__(self, members: int, obs_dim: int, act_dim: int, max_action: float,
                 hidden: Sequence[int] = (256, 256), dropout: float = 0.0):
        super().__init__()
        self.net = MemberMLP(members, obs_dim, hidden, act_dim, dropout, nn.Tanh())
        self.max_action = max_action

    def forward(self, obs: Tensor) -> Tensor:
        return self.max_action * self.net(obs)


class Critics(nn.Module):
    """``n`` Q-functions per member, all K x n of them evaluated in one batched pass.

    Input (K, B, obs), (K, B, act); output (K, n, B).
    """

    def __init__(self, members: int, obs_dim: int, act_dim: int, n: int = 2,
                 hidden: Sequence[int] = (256, 256)):
        super().__init__()
        self.members, self.n = members, n
        self.net = MemberMLP(members * n, obs_dim + act_dim, hidden, 1)

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        members, batch, _ = obs.shape
        x = torch.cat([obs, action], dim=-1)
        x = x.unsqueeze(1).expand(members, self.n, batch, x.shape[-1])
        q = self.net(x.reshape(members * self.n, batch, -1))
        return q.view(members, self.n, batch)

    def q1(self, obs: Tensor, action: Tensor) -> Tensor:
        """The first Q-function of every member alone, (K, B): the actor's objective needs no
        other, so its forward and backward run on a 1/n slice of the weights."""
        x = torch.cat([obs, action], dim=-1)
        for layer in self.net.net:
            if isinstance(layer, MemberLinear):
                x = torch.baddbmm(layer.bias[::self.n], x, layer.weight[::self.n])
            else:
                x = layer(x)
        return x.squeeze(-1)


def rlkit_init(module: nn.Module, last_bound: float, hidden_bias: float = 0.1) -> nn.Module:
    """Re-initialise an MLP as rlkit's ``Mlp`` does (the networks of BEAR's and CQL's D4RL code):
    hidden weights U(+-1/sqrt(fan)) with fan = rlkit's ``fanin_init`` ``size[0]`` of a torch
    (out, in) weight, i.e. the layer's *output* width; hidden biases ``hidden_bias``; the last
    layer's weight and bias U(+-last_bound). Every member gets its own draw."""
    linears = [m for m in module.modules() if isinstance(m, MemberLinear)]
    with torch.no_grad():
        for layer in linears[:-1]:
            bound = 1.0 / math.sqrt(layer.weight.shape[2])
            layer.weight.uniform_(-bound, bound)
            layer.bias.fill_(hidden_bias)
        linears[-1].weight.uniform_(-last_bound, last_bound)
        linears[-1].bias.uniform_(-last_bound, last_bound)
    return module


def check_compile_mode(mode: str) -> None:
    """Refuse a mode torch.compile does not have (agents' configs call it on construction)."""
    if mode not in COMPILE_MODES:
        raise ValueError(f"unknown compile_mode {mode!r}; known: {', '.join(COMPILE_MODES)}")


def compile_calls(owner: object, *names: str, mode: str = "default") -> None:
    """Replace ``owner.<name>`` by its ``torch.compile``d version: a module's ``forward`` (in
    place, so state-dict keys do not change) or a bound method. Used behind agents' ``compile``
    flag; randomness inside keeps eager's generator (``fallback_random``) so a compiled run
    draws the same numbers as an eager one. ``mode`` is torch.compile's: "reduce-overhead"
    replays CUDA graphs on a GPU (the trainer marks each step's start for them)."""
    import torch._inductor.config as inductor_config

    check_compile_mode(mode)
    inductor_config.fallback_random = True
    for name in names:
        target = getattr(owner, name)
        if isinstance(target, nn.Module):
            target.compile(mode=mode)
        else:
            setattr(owner, name, torch.compile(target, mode=mode))


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam as one fused kernel over all tensors (CPU and CUDA), instead of torch's default
    per-tensor loop on the CPU; the same update rule up to floating-point rounding."""
    return torch.optim.Adam(params, lr=lr, fused=True)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging theta' <- tau * theta + (1 - tau) * theta', fused over all tensors."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)
