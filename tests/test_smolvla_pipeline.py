"""The real-class backbone in a DVC pipeline run: SmolVLA (lerobot's own class, tiny, from scratch) added to the
smoke matrix's backbones. Runs on a copy of the session's finished smoke repo, so `dvc repro` runs only the
smolvla stages (pretrain, both fine-tunes, the evaluations, goal_info) and the report stages that read them."""

from __future__ import annotations

import json
import shutil

import pytest
import yaml

from smoke_repo import run

pytestmark = pytest.mark.slow   # ~50 s on top of the `smoke` fixture (tests/conftest.py)

SMOLVLA_STAGES = ("pretrain@smolvla-tabletop", "finetune@smolvla-gift-tabletop", "finetune@smolvla-baseline-tabletop",
                  "evaluate@smolvla-base-tabletop", "evaluate@smolvla-gift-tabletop",
                  "evaluate@smolvla-baseline-tabletop", "evaluate_editor@smolvla-tabletop-ours",
                  "goal_info@smolvla-tabletop", "report", "loss_plots")


def test_smolvla_runs_through_finetune_evaluate_and_the_report(smoke, tmp_path):
    repo = tmp_path / "repo"
    shutil.copytree(smoke["repo"], repo, symlinks=True, ignore=shutil.ignore_patterns(".prefect"))   # server's own
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["backbones"] = [*params["backbones"], "smolvla"]
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))

    out = run(["dvc", "repro"], repo, smoke["server_env"]).stdout
    ran = {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}
    assert ran == set(SMOLVLA_STAGES), ran      # the mini-cogact stages stay cached

    tuned = json.loads((repo / "metrics/finetune/tabletop-smolvla-gift.json").read_text())
    assert tuned["steps"] >= 1 and tuned["params_trainable"] == 8192 + 4160 + 101536   # Proj_g, ZeroConv, expert
    assert json.loads((repo / "metrics/finetune/tabletop-smolvla-baseline.json").read_text())["params_extra"] == 0
    for policy in ("base", "gift", "baseline"):
        evaluation = json.loads((repo / f"metrics/evaluate/smolvla-{policy}-tabletop-gt-42.json").read_text())
        assert evaluation["settings"]["visual_matching"]["episodes"] == 4, policy   # 2 tasks x 2 trials
    info = json.loads((repo / "metrics/goal_info/tabletop-smolvla.json").read_text())
    assert info["policies"]["gift"]["frames"] > 0 and "lerobot" in info["metric"]
    main = (repo / "reports/tables/main_tabletop.md").read_text()
    assert "| smolvla |" in main and "smolvla+GIFT (GT goals)" in main
    summary = json.loads((repo / "metrics/summary/tabletop-smolvla.json").read_text())
    assert set(summary) == {"base", "gift", "baseline"} and set(summary["gift"]) == {"VM"}
    assert "smolvla" in (repo / "reports/tables/goal_information.md").read_text()
