"""GIFT π0.5 uses lerobot's pi05 processors, with frame t taken of the state first."""

from lerobot.policies.pi05.processor_pi05 import make_pi05_pre_post_processors

from lerobot_policy_gift.gift import with_frame_step


def make_gift_pi05_pre_post_processors(config, dataset_stats=None):
    preprocessor, postprocessor = make_pi05_pre_post_processors(config, dataset_stats=dataset_stats)
    return with_frame_step(preprocessor), postprocessor
