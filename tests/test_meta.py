"""Gradient tests of the DAML inner step and meta-objective (float64, tiny networks)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from ohil.meta.adapt import AdaptConfig, Demo, adapt, bc_loss, inner_step, meta_objective, outer_loss
from ohil.models.policy import AdaptationLoss, AdaptationLossConfig, DAMLPolicy, PolicyConfig


@pytest.fixture(autouse=True)
def float64():
    """Gradient checks in double precision; restored afterwards for the other tests."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


def _tiny(kind="linear", bins=0, action_dim=4):
    torch.manual_seed(0)
    cfg = PolicyConfig(
        image_size=(16, 16),
        filters=4,
        conv_layers=2,
        hidden=8,
        fc_layers=2,
        bias_transform=3,
        action_dim=action_dim,
        action_bins=bins,
    )
    policy = DAMLPolicy(cfg).double()
    loss = AdaptationLoss(AdaptationLossConfig(kind), cfg).double()
    return policy, loss


def _demo(t=5, robot=True, seed=0, action_dim=4):
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(t, 3, 16, 16, generator=g)
    if not robot:
        return Demo(images)
    return Demo(images, torch.rand(t, 4, generator=g), torch.rand(t, action_dim, generator=g) * 2 - 1)


def _params(module):
    return {k: v for k, v in module.named_parameters()}


def test_zero_steps_returns_the_same_parameters():
    policy, loss = _tiny()
    params = _params(policy)
    out = adapt(policy, loss, params, _params(loss), _demo(robot=False), AdaptConfig(steps=0))
    assert all(out[k] is params[k] for k in params)


def test_one_step_on_a_linear_model_matches_the_hand_computed_update():
    w = torch.tensor([0.5, -1.0], requires_grad=True)
    x, y = torch.tensor([[1.0, 2.0], [3.0, -1.0]]), torch.tensor([1.0, 0.0])
    out = inner_step(lambda p: ((x @ p["w"] - y) ** 2).mean(), {"w": w}, AdaptConfig(alpha=0.1, clip=0))
    by_hand = w - 0.1 * (2 * x.T @ (x @ w - y) / 2)
    torch.testing.assert_close(out["w"], by_hand)
    clipped = inner_step(lambda p: 100 * (p["w"] ** 2).sum(), {"w": w}, AdaptConfig(alpha=0.1, clip=10))
    torch.testing.assert_close(clipped["w"], w - 0.1 * torch.tensor([10.0, -10.0]))


@pytest.mark.parametrize("kind", ["linear", "temporal"])
def test_meta_gradients_reach_theta_and_psi(kind):
    policy, loss = _tiny(kind)
    tasks = [(_demo(robot=False, seed=1), _demo(seed=2)), (_demo(robot=False, seed=3), _demo(seed=4))]
    value, _ = meta_objective(policy, loss, _params(policy), _params(loss), tasks, AdaptConfig())
    value.backward()
    # Every theta (the inner heads through the second-order path) and every psi.
    for name, p in list(policy.named_parameters()) + list(loss.named_parameters()):
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def _grads(value, params):
    out = torch.autograd.grad(value, list(params.values()), allow_unused=True)
    return [torch.zeros_like(p) if g is None else g for p, g in zip(params.values(), out, strict=True)]


def test_first_order_differs_from_second_order_and_matches_its_reference():
    policy, loss = _tiny()
    inner, outer = _demo(robot=False, seed=1), _demo(seed=2)
    grads = {}
    for first in (False, True):
        params = {k: v.detach().clone().requires_grad_() for k, v in policy.named_parameters()}
        value, _ = meta_objective(policy, loss, params, _params(loss), [(inner, outer)], AdaptConfig(first_order=first))
        grads[first] = _grads(value, params)
    assert any(not torch.allclose(a, b) for a, b in zip(grads[False], grads[True], strict=True))
    # First order: the meta-gradient is the outer gradient at the adapted point.
    params = {k: v.detach().clone().requires_grad_() for k, v in policy.named_parameters()}
    adapted = adapt(policy, loss, params, _params(loss), inner, AdaptConfig(first_order=True))
    leaf = {k: v.detach().requires_grad_() for k, v in adapted.items()}
    bc, pose = outer_loss(policy, leaf, outer)
    ref = _grads(bc + pose, leaf)
    for a, b in zip(grads[True], ref, strict=True):
        torch.testing.assert_close(a, b)


def test_adapt_never_changes_the_meta_parameters():
    policy, loss = _tiny()
    before = {k: v.detach().clone() for k, v in policy.state_dict().items()}
    adapted = adapt(policy, loss, _params(policy), _params(loss), _demo(robot=False), AdaptConfig(steps=3))
    assert any(not torch.equal(adapted[k], before[k]) for k in adapted)
    for k, v in policy.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)


def test_bc_inner_loss_needs_actions():
    policy, _ = _tiny()
    bc = AdaptationLoss(AdaptationLossConfig("bc"), policy.config).double()
    with pytest.raises(ValueError, match="robot demo"):
        adapt(policy, bc, _params(policy), {}, _demo(robot=False), AdaptConfig())
    adapted = adapt(policy, bc, _params(policy), {}, _demo(), AdaptConfig())
    assert not torch.equal(adapted["action_head.weight"], policy.action_head.weight)


def test_standardised_bc_divides_each_dimension_by_its_scale():
    policy, _ = _tiny()
    out, actions = torch.rand(6, 4), torch.rand(6, 4)
    scale = (0.25, 0.5, 2.0, 1.0)
    scaled = DAMLPolicy(dataclasses.replace(policy.config, action_scale=scale))
    by_hand = (((out - actions) / torch.tensor(scale)) ** 2).mean()
    assert torch.allclose(bc_loss(scaled, out, actions), by_hand)
    assert torch.allclose(bc_loss(policy, out, actions), ((out - actions) ** 2).mean())
    with pytest.raises(ValueError, match="one positive scale per action dimension"):
        dataclasses.replace(policy.config, action_scale=(1.0, 1.0))
    with pytest.raises(ValueError, match="cross-entropy"):
        dataclasses.replace(policy.config, action_scale=scale, action_bins=50)


def test_discretised_actions_and_other_action_sizes():
    policy, loss = _tiny(bins=50, action_dim=7)
    tasks = [(_demo(robot=False, seed=1), _demo(seed=2, action_dim=7))]
    value, _ = meta_objective(policy, loss, _params(policy), _params(loss), tasks, AdaptConfig())
    assert torch.isfinite(value)
    out, _ = policy(_demo(action_dim=7).images, _demo(action_dim=7).states)
    assert out.shape == (5, 7 * 50) and policy.actions(out).shape == (5, 7)


def test_overfit_one_meta_batch():
    policy, loss = _tiny()
    tasks = [(_demo(robot=False, seed=s), _demo(seed=s + 10)) for s in range(2)]
    opt = torch.optim.Adam(list(policy.parameters()) + list(loss.parameters()), lr=3e-3)
    first = None
    for _ in range(150):
        value, _ = meta_objective(policy, loss, _params(policy), _params(loss), tasks, AdaptConfig(first_order=True))
        first = first or float(value.detach())
        opt.zero_grad()
        value.backward()
        opt.step()
    assert float(value) < 0.2 * first


def test_reach_is_the_frames_before_the_first_gripper_event():
    from ohil.evaluate.rollout import reach_length

    grip = torch.tensor([-1.0, -1, -1, 1, 1, -1])
    assert reach_length(torch.stack([torch.zeros(6), grip], 1)) == 3
    assert reach_length(torch.stack([torch.zeros(4), -torch.ones(4)], 1)) == 4  # no event: all of it


def test_subgoal_pose_targets_are_the_pose_at_the_next_gripper_event():
    states = torch.arange(7.0)[:, None].repeat(1, 4)  # state t is (t, t, t, t)
    grip = torch.tensor([-1.0, -1, -1, 1, 1, -1, -1])  # close at frame 3, open at frame 5
    actions = torch.cat([torch.zeros(7, 3), grip[:, None]], dim=1)
    demo = Demo(torch.zeros(7, 3, 16, 16), states, actions)
    from ohil.meta.adapt import pose_targets

    sub = pose_targets(demo, 4, "subgoal")[:, 0]
    torch.testing.assert_close(sub, torch.tensor([3.0, 3, 3, 5, 5, 6, 6]))
    torch.testing.assert_close(pose_targets(demo, 3, "final"), states[-1:, :3].expand(7, 3))
    # No gripper event (a push): the end, as the final target.
    still = Demo(demo.images, states, torch.cat([torch.zeros(7, 3), -torch.ones(7, 1)], dim=1))
    torch.testing.assert_close(pose_targets(still, 4, "subgoal"), pose_targets(still, 4, "final"))
    with pytest.raises(ValueError, match="pose target"):
        pose_targets(demo, 4, "middle")


def test_learned_step_sizes_start_at_alpha_and_get_meta_gradients_in_first_order():
    from ohil.meta.learner import MetaLearner, MetaLearnerConfig

    tiny = _tiny()[0]
    policy_cfg = tiny.config
    fixed = MetaLearner(MetaLearnerConfig(policy_cfg, AdaptationLossConfig("bc"), AdaptConfig(alpha=0.02))).double()
    learned = MetaLearner(
        MetaLearnerConfig(
            policy_cfg, AdaptationLossConfig("bc"), AdaptConfig(alpha=0.02, first_order=True, learn_alpha=True)
        )
    ).double()
    fixed.policy.load_state_dict(tiny.state_dict())
    learned.policy.load_state_dict(tiny.state_dict())
    assert fixed.step_sizes() is None
    sizes = learned.step_sizes()
    assert set(sizes) == set(dict(learned.policy.named_parameters()))
    torch.testing.assert_close(torch.stack(list(sizes.values())), torch.full((len(sizes),), 0.02))
    # Starting at alpha, adaptation is the fixed-alpha one.
    demo = _demo(seed=1)
    a, b = fixed.adapt_to(demo), learned.adapt_to(demo)
    for k in a:
        torch.testing.assert_close(a[k], b[k])
    value, _ = learned([(demo, _demo(seed=2))])
    value.backward()
    # Every tensor the bc inner loss moves has its step size trained (the inner heads are
    # not in that loss, so theirs are not).
    for name in ("fc_bias", "image_bias", "convs.0.weight", "fcs.1.weight", "action_head.weight"):
        g = learned.log_alpha[name.replace(".", "__")].grad
        assert g is not None and float(g.abs()) > 0, name
    with pytest.raises(ValueError, match="pose_target"):
        MetaLearnerConfig(policy_cfg, pose_target="middle")


def test_conv_strides_set_the_feature_map_size_and_are_checked():
    cfg = PolicyConfig(image_size=(16, 16), filters=4, conv_layers=2, hidden=8, fc_layers=2, strides=[2, 1])
    assert cfg.strides == (2, 1) and PolicyConfig(conv_layers=3).strides == (2, 2, 2)
    policy = DAMLPolicy(cfg).double()
    assert [c.stride for c in policy.convs] == [(2, 2), (1, 1)]
    out, pose = policy(_demo().images, _demo().states)
    assert out.shape == (5, 4) and pose.shape == (5, 4)
    with pytest.raises(ValueError, match="one positive stride per conv layer"):
        PolicyConfig(conv_layers=4, strides=(2, 2))


def test_the_learned_loss_gets_a_useful_gradient():
    """A small step of psi alone along its meta-gradient lowers the meta-objective: what
    psi learns changes what adaptation does, in the direction that helps."""
    policy, loss = _tiny("linear")
    tasks = [(_demo(robot=False, seed=s), _demo(seed=s + 10)) for s in range(3)]
    psi = {k: v.detach().clone().requires_grad_() for k, v in loss.named_parameters()}
    cfg = AdaptConfig(alpha=0.5)
    before, _ = meta_objective(policy, loss, _params(policy), psi, tasks, cfg)
    grads = _grads(before, psi)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    stepped = {k: (v - 0.05 * g).detach() for (k, v), g in zip(psi.items(), grads, strict=True)}
    after, _ = meta_objective(policy, loss, _params(policy), stepped, tasks, cfg)
    assert float(after) < float(before) - 1e-6, (float(before), float(after))
