"""Prefect flows over the DVC stages: gift-pipeline, gift-ablation, gift-seeds. serve.py registers deployments."""
