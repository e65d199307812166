"""Member-axis layers: each member is an ordinary MLP, and members never mix."""
from __future__ import annotations

import torch
from torch import nn

from spot.nets import Critics, MemberLinear, MemberMLP, soft_update


def test_member_linear_is_k_independent_linear_maps():
    torch.manual_seed(0)
    layer = MemberLinear(3, 5, 4)
    x = torch.randn(3, 7, 5)
    for k in range(3):
        reference = nn.Linear(5, 4)
        with torch.no_grad():
            reference.weight.copy_(layer.weight[k].T)
            reference.bias.copy_(layer.bias[k, 0])
        torch.testing.assert_close(layer(x)[k], reference(x[k]))


def test_gradients_stay_inside_their_member():
    torch.manual_seed(0)
    net = MemberMLP(4, 6, (16, 16), 2, dropout=0.1)
    out = net(torch.randn(4, 8, 6))
    out[2].sum().backward()
    for parameter in net.parameters():
        touched = parameter.grad.flatten(1).abs().sum(dim=1) > 0
        assert touched.tolist() == [False, False, True, False]


def test_dropout_masks_differ_between_members():
    torch.manual_seed(0)
    net = MemberMLP(2, 3, (64,), 1, dropout=0.5)
    with torch.no_grad():
        net.net[0].weight.copy_(net.net[0].weight[:1].expand_as(net.net[0].weight))
        net.net[0].bias.copy_(net.net[0].bias[:1].expand_as(net.net[0].bias))
    hidden = net.net[:3](torch.ones(2, 1, 3).expand(2, 5, 3))
    assert not torch.equal(hidden[0], hidden[1])


def test_critics_shape_and_independence():
    torch.manual_seed(0)
    critics = Critics(members=3, obs_dim=4, act_dim=2, n=2, hidden=(8, 8))
    q = critics(torch.randn(3, 5, 4), torch.randn(3, 5, 2))
    assert q.shape == (3, 2, 5)
    assert not torch.equal(q[:, 0], q[:, 1])


def test_soft_update_is_polyak_averaging():
    source, target = MemberLinear(2, 3, 3), MemberLinear(2, 3, 3)
    expected = [0.1 * s + 0.9 * t for s, t in zip(source.parameters(), target.parameters(),
                                                  strict=True)]
    soft_update(target, source, 0.1)
    for value, want in zip(target.parameters(), expected, strict=True):
        torch.testing.assert_close(value, want)
