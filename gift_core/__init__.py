"""gift_core: the GIFT library (torch / diffusers / peft / mujoco). No orchestration imports here."""

__version__ = "0.1.0"
