"""The simulators give the bytes they gave before the speed-ups of issue #24: expert episodes from a fixed seed
(frames, states, per-step success, privileged state) against fingerprints captured from main at 1b37721
(tests/sim_reference.py). Meta-World's frame digests were regenerated once, on purpose, when its first frame
was fixed to show the goal site at the episode's target (session 13); its states, rewards, privileged state and
success digests did not change. The rewards digests were regenerated once more when they became digests of the
rewards to 10 decimals: door-close and window-close rewards differ by one ulp between numpy's AVX512 and AVX2
math (its dispatch; NPY_DISABLE_CPU_FEATURES gives the AVX2 bytes on an AVX512 CPU), and these tests failed
on an AVX512-BF16 EPYC. Only the 11 Meta-World rewards digests changed, the same under both dispatches."""

import json

import numpy as np
import pytest
import torch

from gift_core.encoders import encode_images, image_encoder
from sim_reference import CASES, PATH, fingerprint, key

REFERENCE = json.loads(PATH.read_text())
FAST = {("tabletop", "pick", "visual_matching"), ("tabletop", "put_in_drawer", "variant_aggregation"),
        ("metaworld", "push-v3", "visual_matching")}


@pytest.mark.parametrize("case", [c if c in FAST else pytest.param(c, marks=pytest.mark.slow) for c in CASES],
                         ids=lambda c: "/".join(c))
def test_expert_episode_is_byte_identical_to_main(case):
    assert fingerprint(*case) == REFERENCE[key(*case)]


@pytest.mark.parametrize("count, batch_size", [(70, 64), (40, 64), (33, 16), (12, 64)])
def test_encoder_batches_give_the_bits_of_one_forward_per_batch(count, batch_size):
    """encode_images splits a batch into forward passes of 16+ images (faster): the features equal those of
    one forward per batch_size chunk, as before."""
    images = np.random.default_rng(count).integers(0, 256, (count, 128, 128, 3), dtype=np.uint8)
    with torch.inference_mode():
        before = torch.cat([image_encoder()(torch.from_numpy(images[i:i + batch_size]))
                            for i in range(0, count, batch_size)])
    assert torch.equal(encode_images(images, batch_size), before)
