"""Backbone registry and adapter API: real frozen encoders, save/load round trip, rollout caching."""

import json

import numpy as np
import pytest
import torch

from gift_core.encoders import (FEATURE_BLOCKS, FEATURE_SHAPE, encode_images, encode_texts, image_encoder,
                                mobilenet_weights_path)
from gift_core.policies import POLICIES, load_policy, make_policy
from gift_core.policies.openvla import ActionTokenizer
from policy_data import SMALL, constructed_episodes, random_inputs

FAMILIES = sorted(POLICIES)


def test_image_encoder_is_pretrained_mobilenet_v2():
    encoder = image_encoder()
    assert not any(p.requires_grad for p in encoder.parameters())
    assert len(encoder.features) == FEATURE_BLOCKS   # the first blocks of MobileNetV2's features, ImageNet weights
    pretrained = torch.load(mobilenet_weights_path(), map_location="cpu", weights_only=True)
    assert all(torch.equal(v, pretrained[f"features.{k}"]) for k, v in encoder.features.state_dict().items())
    images = constructed_episodes(n=1, length=2)[0].images
    features = encode_images(images)
    assert features.shape == (2, *FEATURE_SHAPE)
    assert torch.isfinite(features).all() and features.std() > 0
    assert encode_images(images[:, ::2, ::2]).shape == (2, *FEATURE_SHAPE)  # other sizes are resized


def test_text_encoder_embeds_by_meaning():
    a, b, c = encode_texts(["pick up the red cube", "lift the red block", "open the top drawer"])
    assert a.shape == (384,) and torch.allclose(a.norm(), torch.tensor(1.0))
    assert a @ b > a @ c + 0.1


def test_action_tokenizer_round_trip_within_half_a_bin():
    tokenizer = ActionTokenizer(256)
    actions = torch.linspace(-1, 1, 1001)
    tokens = tokenizer.encode(actions)
    assert tokens.min() == 0 and tokens.max() == 255
    assert (tokenizer.decode(tokens) - actions).abs().max() <= 1 / 256 + 1e-6


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("goal", [False, True])
def test_save_and_from_pretrained_round_trip(family, goal, tmp_path):
    torch.manual_seed(0)
    policy = make_policy(family, **SMALL)
    states = np.random.default_rng(0).normal(size=(50, SMALL["state_dim"]))
    policy.set_normalization(states, np.random.default_rng(1).uniform(-0.3, 0.5, size=(50, 7)))
    if goal:
        policy = policy.with_goal_injection(injection="film")
        torch.nn.init.normal_(policy.injector.film.weight)   # make the goal path matter
    policy.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["type"] == family
    loaded = load_policy(tmp_path)
    assert type(loaded) is type(policy) and loaded.config == policy.config
    inputs = random_inputs()
    outputs = [p.eval().predict_chunk(inputs["f_t"], inputs["text"], inputs["state"], inputs["f_g"] if goal else None,
                                      generator=torch.Generator().manual_seed(3)) for p in (policy, loaded)]
    assert torch.equal(outputs[0], outputs[1])


def test_from_pretrained_rejects_other_family_and_missing_dir(tmp_path):
    make_policy("mini-pi0", **SMALL).save_pretrained(tmp_path / "pi0")
    with pytest.raises(ValueError, match="'mini-pi0'"):
        POLICIES["mini-cogact"].from_pretrained(tmp_path / "pi0")
    with pytest.raises(FileNotFoundError, match="nowhere"):
        load_policy(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="'mini-rt2'"):
        make_policy("mini-rt2")


def test_bad_config_values_are_named():
    with pytest.raises(ValueError, match="n_action_steps=9"):
        make_policy("mini-cogact", chunk_size=8, n_action_steps=9)
    with pytest.raises(ValueError, match="'x0'"):
        make_policy("mini-cogact", prediction_type="x0")


@pytest.mark.parametrize("family", FAMILIES)
def test_goal_is_encoded_once_per_episode(family):
    """reset_episode encodes the goal; act() encodes only observations, once per executed chunk."""
    policy = make_policy(family, **SMALL).with_goal_injection().eval()
    frames = constructed_episodes(n=1, length=11)[0]
    per_episode = 1 + -(-10 // policy.config.n_action_steps)   # the goal once, then one observation per chunk
    calls = []
    hook = image_encoder().register_forward_hook(lambda module, args, out: calls.append(len(args[0])))
    try:
        for episode in range(2):
            policy.reset_episode(frames.instruction, goal_image=frames.goal_image, seed=episode)
            assert calls == [1] * (1 + episode * per_episode)
            for t in range(10):
                action = policy.act({"image": frames.images[t], "state": frames.states[t]})
                assert action.shape == (7,) and action.dtype == np.float32
    finally:
        hook.remove()
    assert len(calls) == 2 * per_episode


def test_image_encoder_inference_path_matches_mobilenet_v2():
    """The eval forward (BatchNorm folded into the convs, channels_last) agrees with MobileNetV2's own layers."""
    encoder = image_encoder()
    images = torch.from_numpy(constructed_episodes(n=1, length=3)[0].images)
    with torch.inference_mode():
        assert torch.allclose(encoder(images), encoder.features(encoder.preprocess(images)), rtol=0, atol=1e-4)
