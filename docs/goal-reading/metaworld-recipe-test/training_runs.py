"""GIFT minus its twin over training runs of one recipe (README, "A second training run"): each folder holds one
run's test-seed records laid out as 3000-steps/ (evaluate/, goal_info_held_out/); every run was evaluated on
the same seeds, so episodes pair by (task, seed) across policies and runs. Per run, then pooled as the report's
training-runs table pools (gift_core.report.pooled_outcomes): a policy's outcome on a seed is its mean over the
runs, the paired bootstrap resamples seeds per task; the interval covers the evaluation seeds given these runs.
`python docs/goal-reading/metaworld-recipe-test/training_runs.py FOLDER FOLDER[@TRAINING_SEED] ...`"""
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from gift_core import paths  # noqa: E402
from gift_core.report import interval_cell, goal_information_summary, pooled_outcomes  # noqa: E402
from gift_core.stats import difference_interval  # noqa: E402

# FOLDER, or FOLDER@SEED for a run the pipeline's `--training-seed SEED` wrote (records `<backbone>-gift-seedSEED-...`)
RUNS = [(Path(a.split("@")[0]), paths.trained_variant("", int(a.split("@")[1])) if "@" in a else "")
        for a in sys.argv[1:]]
FOLDERS = [folder for folder, _ in RUNS]
POLICIES = ("gift", "baseline")
GROUPS = {"reach + push": ["reach-v3", "push-v3"],
          "4 tasks": ["reach-v3", "button-press-topdown-v3", "drawer-open-v3", "push-v3"]}


def episodes(folder: Path, suffix: str, backbone: str) -> tuple[list[dict], list[dict]]:
    return tuple(json.loads((folder / "evaluate" / f"{backbone}-{v}{suffix}-metaworld-gt-42.json").read_text())[
        "episodes"] for v in POLICIES)


backbones = sorted({p.name.split("-gift-")[0] for p in (FOLDERS[0] / "evaluate").glob(f"*-gift{RUNS[0][1]}-metaworld-gt-42.json")})
print("| backbone | tasks | " + " | ".join(f"run {i}: GIFT / twin / GIFT - twin" for i in range(len(FOLDERS)))
      + " | pooled: GIFT / twin / GIFT - twin |")
print("| --- | --- | " + " | ".join("---" for _ in FOLDERS) + " | --- |")
for backbone in backbones:
    for group, tasks in GROUPS.items():
        pairs = [episodes(folder, suffix, backbone) for folder, suffix in RUNS]
        per_run = [pooled_outcomes([pair], "visual_matching", tasks) for pair in pairs]
        if len({o.shape for o in per_run}) != 1:
            raise SystemExit(f"{backbone} {group}: the runs were not evaluated on the same seeds")
        cells = []
        for o in per_run + [pooled_outcomes(pairs, "visual_matching", tasks)]:
            cells.append(f"{100 * o[0].mean():.1f} / {100 * o[1].mean():.1f} / "
                         f"{difference_interval(o, 0, 1).percent(True)}")
        print(f"| {backbone} | {group} | " + " | ".join(cells) + " |")
print()
print("| backbone | held-out shuffled / true, reach + push: " + " | ".join(f"run {i}" for i in range(len(FOLDERS))) + " |")
print("| --- | " + " | ".join("---" for _ in FOLDERS) + " |")
for backbone in backbones:
    cells = []
    for f, suffix in RUNS:   # `run-stage goal_info --training-seed K` writes metaworld-<backbone>-seedK.json
        path = f / "goal_info_held_out" / f"metaworld-{backbone}{suffix}.json"
        if not path.exists():
            cells.append("not measured")
            continue
        summary = goal_information_summary(json.loads(path.read_text())["policies"][f"gift{suffix}"], "metaworld")
        cells.append(interval_cell(summary["goal_dependent"], digits=3))
    print(f"| {backbone} | " + " | ".join(cells) + " |")
