"""Stage loss_plots: pretraining losses of every backbone overlaid per benchmark, and the fine-tunes'."""

from __future__ import annotations

import mlflow
from prefect import task

from gift_core import paths
from gift_core.config import Params
from gift_core.loss_plots import overlay
from tasks.tracking import stage_run

PLOTS = paths.REPORTS / "plots"


def pretrain_curve(benchmark: str, backbone: str):
    return paths.METRICS / "pretrain" / f"{benchmark}-{backbone}-loss.csv"


def finetune_curve(benchmark: str, backbone: str, variant: str):
    return paths.METRICS / "finetune" / f"{benchmark}-{backbone}-{variant}-loss.csv"


@task(name="loss_plots")
def loss_plots(params: Params) -> dict:
    with stage_run(params, "loss_plots", "loss_plots"):
        written = []
        for benchmark in params.evaluate.benchmarks:
            variants = params.finetune.variants + (params.ablations.variants
                                                   if benchmark == params.ablations.benchmark else [])
            figures = [
                overlay({b: pretrain_curve(benchmark, b) for b in params.backbones},
                        PLOTS / f"pretrain_{benchmark}.png", f"Pretraining loss on {benchmark}"),
                overlay({f"{b} {v}": finetune_curve(benchmark, b, v) for b in params.backbones for v in variants},
                        PLOTS / f"finetune_{benchmark}.png", f"Fine-tuning loss on {benchmark}"),
            ]
            written += [str(f) for f in figures if f]
        for figure in written:
            mlflow.log_artifact(figure, "plots")
        return {"plots": written}
