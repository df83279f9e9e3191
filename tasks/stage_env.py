"""The environment every stage runs with (standard library only, so the test suite's conftest reads it before
anything imports mujoco or Prefect). The Makefile exports the same (tests/test_make.py checks); outside make
`gift` fills these in where the caller has not set them (tasks/cli.py)."""

import os

STAGE_ENV = {
    "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1",
    "PREFECT_HOME": os.path.join(os.getcwd(), ".prefect"), "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "120",   # Prefect's 20 s timed out on 2 loaded cores
    "PREFECT_LOGGING_LEVEL": "INFO", "PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL": "WARNING",
    "MLFLOW_ALLOW_FILE_STORE": "true",
}
# third-party deprecation notices a user can do nothing about: (start of the message, category)
QUIET_WARNINGS = (("Support for Transformers < 5.6 is deprecated", FutureWarning),)   # peft, on lerobot's pin
STAGE_ENV["PYTHONWARNINGS"] = ",".join(f"ignore:{message}:{category.__name__}" for message, category in QUIET_WARNINGS)
