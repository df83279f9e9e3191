"""GIFT as a LeRobot policy plugin: `--policy.type=gift_smolvla` (and, on lerobot >= 0.6, `gift_pi0` and
`gift_pi05`) in lerobot's own tools.

lerobot's `register_third_party_plugins()` imports every installed distribution named `lerobot_policy_*`
(`make setup` installs this folder with `pip install -e --no-deps`); importing it registers the configs.
The modules follow lerobot's naming: configuration_<type>, modeling_<type>, processor_<type>; what the families
share is in `gift` (the goal pathway) and `paligemma` (π0 / π0.5).
"""

import lerobot
from packaging.version import Version

from lerobot_policy_gift.configuration_gift_smolvla import GiftSmolVLAConfig

# π0 / π0.5 run on stock transformers from lerobot 0.6 on (in-tree pi_gemma); 0.4 needs a git-only fork
PI_FAMILIES = Version(lerobot.__version__) >= Version("0.6")
if PI_FAMILIES:
    from lerobot_policy_gift.configuration_gift_pi0 import GiftPI0Config
    from lerobot_policy_gift.configuration_gift_pi05 import GiftPI05Config

__all__ = ["GiftSmolVLAConfig", "PI_FAMILIES", *(["GiftPI0Config", "GiftPI05Config"] if PI_FAMILIES else [])]
