"""The real-class backbone in a DVC pipeline run: SmolVLA (lerobot's own class, tiny, from scratch) added to the
smoke matrix's backbones, on a copy of the session's finished smoke repo. `dvc repro evaluate@smolvla-gift-tabletop`
then runs exactly its chain, pretrain -> GIFT fine-tune -> evaluation with GT goals, and nothing of mini-cogact's.
The other smolvla stages (base / baseline evaluations, the editor-goal evaluation, goal_info) and the report with
smolvla rows ran the same way by hand (README, SmolVLA); goal_info's lerobot body is tested in test_lerobot_policy."""

from __future__ import annotations

import json

import pytest
import yaml

from smoke_repo import copy_finished_repo, run, zygote

pytestmark = pytest.mark.slow   # three stage processes on top of the `smoke` fixture (tests/conftest.py)

CHAIN = ("pretrain@smolvla-tabletop", "finetune@smolvla-gift-tabletop", "evaluate@smolvla-gift-tabletop")


def test_smolvla_runs_through_finetune_and_evaluate_in_dvc(smoke, tmp_path):
    repo = tmp_path / "repo"
    copy_finished_repo(smoke["repo"], repo)
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["backbones"] = [*params["backbones"], "smolvla"]
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))

    with zygote(repo, smoke["server_env"]) as (env, forked):   # forked as under `gift pipeline`
        out = run(["dvc", "repro", CHAIN[-1]], repo, env).stdout
    assert forked == [len(CHAIN)], forked
    ran = {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}
    assert ran == set(CHAIN), ran      # the mini-cogact stages stay cached

    tuned = json.loads((repo / "metrics/finetune/tabletop-smolvla-gift.json").read_text())
    assert tuned["steps"] >= 1 and tuned["params_trainable"] == 8192 + 4160 + 101536   # Proj_g, ZeroConv, expert
    evaluation = json.loads((repo / "metrics/evaluate/smolvla-gift-tabletop-gt-42.json").read_text())
    assert evaluation["uses_goal"] and evaluation["settings"]["visual_matching"]["episodes"] == 4   # 2 tasks x 2
    status = json.loads(run(["dvc", "status", "--json"], repo, smoke["env"]).stdout)
    assert not any(name.split(":")[-1] in CHAIN for name in status), status   # recorded in dvc.lock
