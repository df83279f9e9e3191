"""Stages editor_pretrain, editor_lora and editor_susie over gift_core.editor."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from prefect import task

from gift_core import paths
from gift_core.atomic import write_file
from gift_core.config import Params
from gift_core.editor.data import Triples, load_triples
from gift_core.editor.lora import train_editor_lora
from gift_core.editor.pretrain import train_editor_base
from gift_core.editor.susie import train_susie
from tasks.tracking import stage_run, write_metrics


def editor_base(params: Params) -> str:
    """The editor's base checkpoint: the in-pipeline pretrained tiny model, or a hub id / local folder."""
    return str(paths.editor_base_dir()) if params.editor.base == "embedded" else params.editor.base


def editor_benchmarks(params: Params) -> list[str]:
    """The benchmarks whose triples train the editor: all but `editor.excluded_benchmarks`."""
    return [b for b in params.benchmarks if b not in params.editor.excluded_benchmarks]


def train_triples(params: Params) -> Triples:
    """The train triples of the editor's benchmarks: one mixed editor training set, as in the paper."""
    parts = [load_triples(paths.split_dir(b), "train") for b in editor_benchmarks(params)]
    return Triples(first=np.concatenate([p.first for p in parts]), last=np.concatenate([p.last for p in parts]),
                   instructions=[i for p in parts for i in p.instructions], tasks=[t for p in parts for t in p.tasks],
                   episode_indices=[i for p in parts for i in p.episode_indices],
                   seeds=[s for p in parts for s in p.seeds])


@task(name="editor_pretrain")
def editor_pretrain(params: Params) -> dict:
    out = paths.editor_base_dir()
    with stage_run(params, "editor_pretrain", "editor_pretrain", log_params={"pretrain": params.editor.pretrain.model_dump(),
                                                                              "resolution": params.editor.resolution}):
        if params.editor.base != "embedded":
            # Paper scale: the public checkpoint is the base; record which one instead of pretraining.
            write_file(out / "BASE.json", json.dumps({"base": params.editor.base}))
            metrics = {"pretrained_here": False, "base": params.editor.base}
        else:
            metrics = {"pretrained_here": True, **train_editor_base(train_triples(params), out, params.editor,
                                                                    seed=params.seed)}
        write_metrics(paths.metrics_path("editor_pretrain", "base"), metrics)
        return metrics


@task(name="editor_lora")
def editor_lora(params: Params) -> dict:
    with stage_run(params, "editor_lora", "editor_lora", log_params={"lora": params.editor.lora.model_dump()}):
        metrics = train_editor_lora(train_triples(params), editor_base(params), paths.editor_lora_dir(),
                                    params.editor, seed=params.seed)
        write_metrics(paths.metrics_path("editor_lora", "lora"), metrics)
        return metrics


@task(name="editor_susie")
def editor_susie(params: Params) -> dict:
    with stage_run(params, "editor_susie", "editor_susie"):
        metrics = train_susie(train_triples(params), editor_base(params), paths.editor_susie_dir(), params.editor,
                              seed=params.seed)
        write_metrics(paths.metrics_path("editor_susie", "susie"), metrics)
        return metrics
