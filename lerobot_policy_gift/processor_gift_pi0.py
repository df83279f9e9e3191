"""GIFT π0 uses lerobot's pi0 processors, with frame t taken of the state first."""

from lerobot.policies.pi0.processor_pi0 import make_pi0_pre_post_processors

from lerobot_policy_gift.gift import with_frame_step


def make_gift_pi0_pre_post_processors(config, dataset_stats=None):
    preprocessor, postprocessor = make_pi0_pre_post_processors(config, dataset_stats=dataset_stats)
    return with_frame_step(preprocessor), postprocessor
