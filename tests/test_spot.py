"""SPOT's math: the density estimates, the frozen behaviour model, Q normalisation, the lambda
schedule, and what each Table 7 variant changes."""
from __future__ import annotations

import math

import pytest
import torch

from spot.agent import SPOT, SPOTConfig
from spot.agents import Batch
from spot.behavior import VAE, BehaviorConfig, TanhGaussianBehavior

OBS, ACT = 3, 2


def tiny_vae(seed=0):
    torch.manual_seed(seed)
    return VAE(1, OBS, ACT, 1.0, BehaviorConfig(hidden=(5, 5)))


def tiny_spot(variant="spot", **overrides):
    torch.manual_seed(0)
    config = SPOTConfig(variant=variant, hidden=(8, 8), behavior_hidden=(6, 6),
                        policy_freq=1, **overrides)
    return SPOT(config, OBS, ACT, max_action=1.0)


def batch(seed=1, n=16):
    generator = torch.Generator().manual_seed(seed)
    return Batch(torch.randn(1, n, OBS, generator=generator),
                 torch.rand(1, n, ACT, generator=generator) * 2 - 1,
                 torch.randn(1, n, generator=generator),
                 torch.randn(1, n, OBS, generator=generator), torch.ones(1, n))


def mlp_by_hand(layers, x, final=None):
    """Apply MemberLinear layers (member 0) with ReLU between them, written out."""
    for i, layer in enumerate(layers):
        x = x @ layer.weight[0] + layer.bias[0, 0]
        if i < len(layers) - 1:
            x = torch.relu(x)
    return final(x) if final else x


def test_elbo_estimate_matches_a_hand_computation():
    vae = tiny_vae()
    s, a = torch.randn(1, 4, OBS), torch.rand(1, 4, ACT) * 2 - 1
    L = 3
    torch.manual_seed(7)
    estimate = vae.elbo_neg_log_density(s, a, samples=L)[0]

    linear = lambda net: [m for m in net.net if hasattr(m, "weight")]  # noqa: E731
    h = torch.relu(mlp_by_hand(linear(vae.encoder), torch.cat([s[0], a[0]], -1)))
    mean = h @ vae.mean_head.weight[0] + vae.mean_head.bias[0, 0]
    log_std = (h @ vae.log_std_head.weight[0] + vae.log_std_head.bias[0, 0]).clamp(-4, 15)
    torch.manual_seed(7)
    noise = torch.randn(1, 4, L, 2 * ACT)[0]
    expected = []
    for i in range(4):
        z = mean[i] + log_std[i].exp() * noise[i]  # (L, d_z)
        decoded = mlp_by_hand(linear(vae.decoder), torch.cat([s[0, i].expand(L, OBS), z], -1),
                              torch.tanh)
        mse = ((decoded - a[0, i]) ** 2).mean()
        kl = -0.5 * (1 + 2 * log_std[i] - mean[i] ** 2 - (2 * log_std[i]).exp()).mean()
        expected.append(mse + 0.5 * kl)
    torch.testing.assert_close(estimate, torch.stack(expected))


def test_iwae_estimate_tightens_as_samples_grow():
    vae = tiny_vae()
    s, a = torch.randn(1, 64, OBS), torch.rand(1, 64, ACT) * 2 - 1
    torch.manual_seed(0)
    means = {L: torch.stack([vae.iwae_neg_log_density(s, a, L) for _ in range(40)]).mean()
             for L in (1, 10, 100)}
    # -log p estimates: an upper bound on -log p that decreases towards it as L grows.
    assert means[1] > means[10] > means[100]


def test_iwae_with_one_sample_is_the_nat_scale_elbo():
    vae = tiny_vae()
    s, a = torch.randn(1, 8, OBS), torch.rand(1, 8, ACT) * 2 - 1
    torch.manual_seed(3)
    iwae = vae.iwae_neg_log_density(s, a, 1)
    torch.manual_seed(3)
    mean, log_std, z, decoded = vae._latents(s, a, 1)
    variance = 0.5 / 4
    reconstruction = ((a.unsqueeze(2) - decoded) ** 2).sum(-1) / (2 * variance) + \
        0.5 * ACT * math.log(2 * math.pi * variance)
    kl_sampled = (-0.5 * z**2 - 0.5 * math.log(2 * math.pi)).sum(-1) - (
        -0.5 * ((z - mean.unsqueeze(2)) / log_std.exp().unsqueeze(2)) ** 2
        - log_std.unsqueeze(2) - 0.5 * math.log(2 * math.pi)).sum(-1)
    torch.testing.assert_close(iwae, (reconstruction - kl_sampled)[..., 0])


def test_no_gradient_reaches_the_frozen_behaviour_model():
    agent = tiny_spot()
    before = {k: v.clone() for k, v in agent.behavior.state_dict().items()}
    b = batch()
    pi = agent.actor(b.observations)
    penalty = agent.neg_log_density(b.observations, pi)
    grad = torch.autograd.grad(penalty.sum(), pi, retain_graph=True)[0]
    assert grad.abs().sum() > 0
    for _ in range(3):
        agent.update(b, step=0)
    assert all(p.grad is None for p in agent.behavior.parameters())
    for key, value in agent.behavior.state_dict().items():
        assert torch.equal(value, before[key]), key


def test_q_normalisation_makes_the_q_term_scale_free():
    agent, plain = tiny_spot(), tiny_spot("no_qnorm")
    q, n = torch.randn(1, 32) + 3.0, torch.rand(1, 32)
    normalised = agent.actor_loss(q, n, 0.1)
    torch.testing.assert_close(agent.actor_loss(100 * q, n, 0.1), normalised)
    torch.testing.assert_close(normalised, -q.mean(1) / q.abs().mean(1) + 0.1 * n.mean(1))
    torch.testing.assert_close(plain.actor_loss(q, n, 0.1), -q.mean(1) + 0.1 * n.mean(1))


def test_lambda_decays_linearly_to_its_floor():
    agent = tiny_spot(lam=0.5, lam_decay_steps=1000, lam_end=0.2)
    assert [agent.lam_at(t) for t in (0, 500, 800, 1000, 5000)] == pytest.approx(
        [0.5, 0.25, 0.1, 0.1, 0.1])
    assert tiny_spot(lam=0.5).lam_at(10**6) == 0.5


def test_gaussian_variant_uses_the_tanh_gaussian_density_on_the_elbo_scale():
    """n = -log pi_beta(a|s) in nats times beta / (2 d_a), the factor between nats and SPOT's
    scaled ELBO (so a released lambda means the same for both models); or plain nats."""
    agent = tiny_spot("gaussian")
    assert isinstance(agent.behavior, TanhGaussianBehavior)
    b = batch()
    nats = -agent.behavior.log_density(b.observations, b.actions)
    torch.testing.assert_close(agent.neg_log_density(b.observations, b.actions),
                               nats * 0.5 / (2 * ACT))
    in_nats = tiny_spot("gaussian", gaussian_units="nats")
    torch.testing.assert_close(in_nats.neg_log_density(b.observations, b.actions), nats)


def test_reward_shift_moves_the_backup_by_the_shift():
    """AntMaze's r - 1: the critic's target is the shifted reward's, so its loss equals that
    of an unshifted agent given rewards - 1."""
    assert SPOTConfig.defaults_for("antmaze-umaze-v2")["reward_shift"] == -1.0
    assert "reward_shift" not in SPOTConfig.defaults_for("zoo/hopper-medium")
    b = batch()
    torch.manual_seed(5)
    shifted = tiny_spot(reward_shift=-1.0).update(b, step=0)["critic_loss"]
    torch.manual_seed(5)
    by_hand = tiny_spot().update(b._replace(rewards=b.rewards - 1.0), step=0)["critic_loss"]
    torch.testing.assert_close(shifted, by_hand)
    torch.manual_seed(5)
    assert not torch.allclose(tiny_spot().update(b, step=0)["critic_loss"], shifted)


def test_stochastic_actor_objective_is_on_the_smaller_critic():
    """SAC as the base learner: the actor's Q term is min(Q1, Q2), not Q1 alone."""
    agent = tiny_spot("stochastic")
    b = batch()
    with torch.no_grad():  # make Q2 the smaller one everywhere
        agent.critic.net.net[-1].bias[1::2] -= 100.0
    sampled, seen = [], {}
    sample, actor_loss = agent.actor.sample, agent.actor_loss

    def recording_sample(obs):
        sampled.append(sample(obs))
        return sampled[-1]

    def recording_loss(q, penalty, lam):
        with torch.no_grad():  # the critic as the actor's step sees it
            seen["q"], seen["both"] = q, agent.critic(b.observations, sampled[-1][0])
        return actor_loss(q, penalty, lam)

    agent.actor.sample, agent.actor_loss = recording_sample, recording_loss
    agent.update(b, step=0)
    torch.testing.assert_close(seen["q"], seen["both"].min(dim=1).values)
    assert (seen["both"][:, 1] < seen["both"][:, 0]).all()


def test_behaviour_model_is_the_same_whichever_variant_fits_it(tmp_path, monkeypatch):
    """The behaviour model's initial weights come from the fit's own generator, not from the
    global one after the agent's networks (whose draws differ by variant), so SPOT and the
    stochastic variants share one cached model and get the same one when fitting it."""
    class Data:  # what pretrain reads of a Dataset
        name, view = "tiny", "qlearning"
        observations = torch.randn(64, OBS).numpy()
        actions = (torch.rand(64, ACT) * 2 - 1).numpy()

        def __len__(self):
            return 64

    fitted = {}
    for variant in ("spot", "stochastic"):
        monkeypatch.setenv("SPOT_DATA_DIR", str(tmp_path / variant))  # no cache shared
        agent = tiny_spot(variant, behavior_steps=20)
        agent.pretrain(Data(), lambda x: x, seeds=[0], progress=False)
        fitted[variant] = agent.behavior.state_dict()
    for key, value in fitted["spot"].items():
        assert torch.equal(value, fitted["stochastic"][key]), key


def test_stochastic_variants_differ_only_by_the_entropy_term():
    b = batch()
    plain, entropy = tiny_spot("stochastic"), tiny_spot("stochastic_entropy")
    torch.manual_seed(5)
    m_plain = plain.update(b, step=0)
    torch.manual_seed(5)
    m_entropy = entropy.update(b, step=0)
    torch.testing.assert_close(m_plain["critic_loss"], m_entropy["critic_loss"])
    # alpha starts at 1: the entropy variant's loss is the plain loss + mean log pi.
    torch.testing.assert_close(m_entropy["actor_loss"],
                               m_plain["actor_loss"] - m_plain["entropy"])
    assert "alpha" in m_entropy and "alpha" not in m_plain


def test_stochastic_backup_has_no_entropy_term():
    b = batch()
    agent = tiny_spot("stochastic_entropy")
    with torch.no_grad():
        agent.log_alpha.fill_(5.0)  # a large temperature would move an entropy backup
    torch.manual_seed(5)
    high = agent.update(b, step=0)["critic_loss"]
    agent = tiny_spot("stochastic_entropy")
    torch.manual_seed(5)
    assert torch.equal(agent.update(b, step=0)["critic_loss"], high)


def test_dropout_is_active_in_the_target_actor_but_not_when_acting():
    agent = tiny_spot(actor_dropout=0.5)
    s = torch.randn(1, 64, OBS)
    assert not torch.equal(agent.actor_target(s), agent.actor_target(s))
    assert torch.equal(agent.act(s), agent.act(s))


def test_released_lambda_is_the_default_per_dataset():
    assert SPOTConfig.defaults_for("zoo/hopper-medium") == {"lam": 0.1}
    assert SPOTConfig.defaults_for("halfcheetah-medium-expert-v2") == {"lam": 1.0}
    antmaze = SPOTConfig.defaults_for("antmaze-large-play-v2")
    assert antmaze["lam"] == 0.025 and antmaze["actor_dropout"] == 0.0
    assert antmaze["normalize_states"] is False


def test_unknown_variant_is_refused():
    from spot.config import config_from_dict
    from spot.errors import SpotError

    with pytest.raises(SpotError, match="unknown SPOT variant 'no_q'"):
        config_from_dict(SPOTConfig, {"variant": "no_q"})


def test_concurrent_fits_of_one_behaviour_model_train_it_once(tmp_path, monkeypatch):
    import threading
    import time

    from spot.behavior import fit_behavior

    monkeypatch.setenv("SPOT_DATA_DIR", str(tmp_path))
    config = BehaviorConfig(hidden=(5, 5), steps=60)  # tiny_vae's widths
    obs, act = torch.randn(50, OBS), torch.rand(50, ACT) * 2 - 1
    calls, models = [], [tiny_vae(seed) for seed in (1, 2)]

    def counted(original):
        def loss(*args):
            calls.append(1)
            if len(calls) == 1:
                time.sleep(0.5)  # the other thread arrives while this one is fitting
            return original(*args)
        return loss

    for model in models:
        model.loss = counted(model.loss)
    workers = [threading.Thread(target=fit_behavior, args=(model, obs, act, config, 0,
                                                           {"dataset": "x"}, False))
               for model in models]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    assert len(calls) == config.steps  # one fit; the other waited and loaded it
    for a, b in zip(models[0].parameters(), models[1].parameters(), strict=True):
        assert torch.equal(a, b)


def test_behaviour_fit_records_its_loss_and_an_interrupted_fit_keeps_the_record(tmp_path,
                                                                                 monkeypatch):
    import json

    from spot.behavior import behavior_cache_dir, fit_behavior

    monkeypatch.setenv("SPOT_DATA_DIR", str(tmp_path))
    config = BehaviorConfig(hidden=(5, 5), steps=60)
    obs, act = torch.randn(50, OBS), torch.rand(50, ACT) * 2 - 1
    model = tiny_vae(1)
    original, calls = model.loss, []

    def dies_at_step_45(*args):
        calls.append(1)
        if len(calls) == 45:
            raise KeyboardInterrupt
        return original(*args)

    model.loss = dies_at_step_45
    with pytest.raises(KeyboardInterrupt):
        fit_behavior(model, obs, act, config, 0, {"dataset": "x"}, False, checkpoint_every=20)
    fit_behavior(tiny_vae(1), obs, act, config, 0, {"dataset": "x"}, False, checkpoint_every=20)
    (record,) = [json.loads(p.read_text()) for p in behavior_cache_dir().glob("*.json")]
    assert record["dataset"] == "x"
    history = record["loss_history"]
    assert [h["step"] for h in history] == [20, 40, 60]
    assert all(len(h["loss"]) == 1 for h in history)  # one value per member
    assert history[-1]["loss"][0] < history[0]["loss"][0]
