"""GoalInjector: zero-init equivalence, Proj_g = Proj_o at init, gradient flow, the trainable set."""

import pytest
import torch

from gift_core.injection import GoalInjector
from gift_core.policies import POLICIES, make_policy
from policy_data import SMALL, random_inputs

FAMILIES = sorted(POLICIES)
EQUIVALENT = {"gift": {}, "no_contrast": {"semantic_contrast": False}, "film": {"injection": "film"}}
DISRUPTIVE = {"cross_attn": {"injection": "cross_attn"}, "no_language": {"use_language": False}}


def base_and_gift(family: str, **variant):
    torch.manual_seed(0)
    base = make_policy(family, **SMALL).eval()
    return base, base.with_goal_injection(**variant).eval()


def chunks(policy, inputs, f_g=None):
    return policy.predict_chunk(inputs["f_t"], inputs["text"], inputs["state"], f_g,
                                generator=torch.Generator().manual_seed(7))


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("variant", sorted(EQUIVALENT))
def test_gift_equals_base_at_init(family, variant):
    base, gift = base_and_gift(family, **EQUIVALENT[variant])
    inputs = random_inputs()
    expected = chunks(base, inputs)
    for seed in (1, 2):  # several random goals
        goal = 6 * torch.rand(inputs["f_g"].shape, generator=torch.Generator().manual_seed(seed))
        assert (chunks(gift, inputs, goal) - expected).abs().max() <= 1e-6


@pytest.mark.parametrize("variant", sorted(DISRUPTIVE))
def test_cross_attention_and_no_language_change_outputs_at_init(variant):
    """Where zero-init equivalence does not hold by design (the paper's unstable variants)."""
    base, gift = base_and_gift("mini-cogact", **DISRUPTIVE[variant])
    inputs = random_inputs()
    assert (chunks(gift, inputs, inputs["f_g"]) - chunks(base, inputs)).abs().max() > 1e-3


def test_proj_g_is_a_copy_of_proj_o_and_zero_conv_is_zero():
    base, gift = base_and_gift("mini-openvla")
    proj_o, proj_g = gift.proj_o.state_dict(), gift.injector.proj_g.state_dict()
    assert proj_o.keys() == proj_g.keys()
    for name in proj_o:
        assert torch.equal(proj_o[name], proj_g[name])
        assert proj_o[name].data_ptr() != proj_g[name].data_ptr()   # a copy, not shared
    assert torch.count_nonzero(gift.injector.zero_conv.weight) == 0
    assert torch.count_nonzero(gift.injector.zero_conv.bias) == 0


@pytest.mark.parametrize("family", FAMILIES)
def test_zero_conv_learns_then_proj_g_gets_gradient(family):
    _, gift = base_and_gift(family)
    trainable = gift.freeze_for_finetune()
    optimizer = torch.optim.AdamW(trainable, lr=1e-3)
    inputs = random_inputs(batch=4)
    batch = {**inputs, "actions": torch.rand(4, gift.config.chunk_size, 7) * 2 - 1}

    gift.compute_loss(batch, torch.Generator().manual_seed(0)).backward()
    assert gift.injector.zero_conv.weight.grad.abs().sum() > 0
    # through a zero ZeroConv, Proj_g's first gradient is exactly zero (ControlNet's behaviour)
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in gift.injector.proj_g.parameters())
    optimizer.step()
    optimizer.zero_grad()
    assert torch.count_nonzero(gift.injector.zero_conv.weight) > 0

    gift.compute_loss(batch, torch.Generator().manual_seed(0)).backward()
    assert all(p.grad.abs().sum() > 0 for p in gift.injector.proj_g.parameters())


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("injection,layer", [("zeroconv", "zero_conv"), ("film", "film"), ("cross_attn", "cross_attn")])
def test_exactly_proj_g_injection_and_action_head_are_trainable(family, injection, layer):
    _, gift = base_and_gift(family, injection=injection)
    gift.freeze_for_finetune()
    trainable = {name for name, p in gift.named_parameters() if p.requires_grad}
    allowed = ("injector.proj_g.", f"injector.{layer}.", "action_head.")
    if injection == "cross_attn":
        allowed += ("injector.norm.",)
    assert trainable == {name for name, _ in gift.named_parameters() if name.startswith(allowed)}
    assert any(n.startswith("injector.proj_g.") for n in trainable)
    assert any(n.startswith(f"injector.{layer}.") for n in trainable)
    assert any(n.startswith("action_head.") for n in trainable)
    assert not any(n.startswith(("proj_o.", "trunk.", "text_proj.", "state_proj.")) for n in trainable)


def test_baseline_trains_only_the_action_head():
    base, _ = base_and_gift("mini-pi0")
    base.freeze_for_finetune()
    trainable = {name for name, p in base.named_parameters() if p.requires_grad}
    assert trainable and all(name.startswith("action_head.") for name in trainable)


def test_unknown_injection_is_rejected():
    with pytest.raises(ValueError, match="'adapter'"):
        GoalInjector(torch.nn.Conv2d(1280, 8, 1), 8, injection="adapter")


def test_gift_policy_without_goal_fails_clearly():
    _, gift = base_and_gift("mini-openvla")
    inputs = random_inputs()
    with pytest.raises(ValueError, match="needs a goal"):
        gift.predict_chunk(inputs["f_t"], inputs["text"], inputs["state"])
