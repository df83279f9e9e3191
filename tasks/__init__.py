"""Prefect tasks: thin wrappers over gift_core, one module per stage body. MLflow lives here, not in gift_core."""
