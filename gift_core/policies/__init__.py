"""Backbone registry: a registered name -> its policy class, LeRobot style.

Light to import: the names are plain data and a class (with torch) is imported on first use, so config
validation reads the registry without paying for torch. Mini families are `MiniVLA` subclasses; lerobot
backbones (gift_core.policies.lerobot_family) wrap lerobot's own policy classes.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path

# mini family name -> "module:Class"
MINI_FAMILIES = {
    "mini-openvla": "gift_core.policies.openvla:MiniOpenVLA",
    "mini-cogact": "gift_core.policies.cogact:MiniCogACT",
    "mini-pi0": "gift_core.policies.pi0:MiniPi0",
}
# lerobot backbone name -> lerobot policy type of its base policy (pi0, pi05: lerobot >= 0.6)
LEROBOT_BACKBONES = {"smolvla": "smolvla", "pi05": "pi05", "pi0": "pi0"}
BACKBONES = (*MINI_FAMILIES, *LEROBOT_BACKBONES)


def policy_class(name: str):
    """The MiniVLA subclass of a registered mini family."""
    if name not in MINI_FAMILIES:
        raise ValueError(f"unknown mini backbone {name!r}; registered: {sorted(MINI_FAMILIES)}")
    module, cls = MINI_FAMILIES[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_config(name: str, **fields):
    return policy_class(name).config_class(**fields)


def make_policy(name: str, **fields):
    """A freshly initialised policy of a registered mini family; `fields` override its config defaults."""
    cls = policy_class(name)
    return cls(cls.config_class(**fields))


def load_policy(directory: str | Path):
    """Load any registered policy saved with `save_pretrained` (the family is read from config.json);
    a lerobot checkpoint (smolvla, pi0, pi05 and their gift_ types) loads as a LeRobotVLA."""
    from gift_core.policies.base import CONFIG_NAME
    from gift_core.policies.lerobot_family import LeRobotVLA, is_lerobot_checkpoint

    config_path = Path(directory) / CONFIG_NAME
    if not config_path.exists():
        raise FileNotFoundError(f"no policy at {directory} (missing {CONFIG_NAME})")
    if is_lerobot_checkpoint(directory):
        return LeRobotVLA.from_pretrained(directory)
    return policy_class(json.loads(config_path.read_text())["type"]).from_pretrained(directory)


def __getattr__(name: str):
    """MiniVLA, PolicyConfig and POLICIES (name -> class of every mini family) on first use."""
    if name in ("MiniVLA", "PolicyConfig"):
        return getattr(importlib.import_module("gift_core.policies.base"), name)
    if name == "POLICIES":
        return {family: policy_class(family) for family in MINI_FAMILIES}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["BACKBONES", "LEROBOT_BACKBONES", "MINI_FAMILIES", "load_policy", "make_config", "make_policy",
           "policy_class"]
