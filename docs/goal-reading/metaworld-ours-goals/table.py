"""GIFT with the embedded editor's `ours` goals against GT goals and the no-goal twin on the Meta-World test
seeds (README, "#22 on Meta-World"): the 3000-step seed-0 policies of ../metaworld-recipe-test/3000-steps,
whose GT and twin records are read from there. Recovery = (GIFT with ours - twin) / (GIFT with GT - twin), the
share of the GT goal's gain that the generated goal keeps (#22 asks for >= 0.7); its interval comes from the
same paired bootstrap resamples (seeds per task, shared by the three policies); a resample without a GT gain
counts as no recovery (-inf), so the interval is conservative where the GT gain is small.
`python docs/goal-reading/metaworld-ours-goals/table.py`; the second training run (seed 1) with the same goals:
`... table.py docs/goal-reading/metaworld-ours-goals/seed1 docs/goal-reading/metaworld-recipe-test/3000-steps-seed1`
(the folder of the `ours` records, then the folder of the GT and twin records)."""
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from gift_core.report import interval_cell  # noqa: E402
from gift_core.stats import (average_intervals, bootstrap_task_means, difference_interval,  # noqa: E402
                             paired_outcomes, percentile_interval)

HERE = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent
GT_RUNS = (Path(sys.argv[2]) if len(sys.argv) > 2
           else Path(__file__).parent.parent / "metaworld-recipe-test" / "3000-steps") / "evaluate"
GROUPS = {"reach + push": ["reach-v3", "push-v3"],
          "4 tasks": ["reach-v3", "button-press-topdown-v3", "drawer-open-v3", "push-v3"]}


def episodes(path: Path) -> list[dict]:
    return json.loads(path.read_text())["episodes"]


print("| backbone | tasks | GIFT (GT) | GIFT (ours) | twin | GIFT (ours) - twin | GIFT (GT) - GIFT (ours) | recovery |")
print("| --- | --- | --- | --- | --- | --- | --- | --- |")
for path in sorted((HERE / "evaluate").glob("*-gift-metaworld-ours-42.json")):
    backbone = path.name.split("-gift-")[0]
    runs = [episodes(GT_RUNS / f"{backbone}-gift-metaworld-gt-42.json"), episodes(path),
            episodes(GT_RUNS / f"{backbone}-baseline-metaworld-gt-42.json")]
    for group, tasks in GROUPS.items():
        o = paired_outcomes(runs, "visual_matching", tasks)
        rates = average_intervals(o)
        samples = bootstrap_task_means(o)
        gain_gt, gain_ours = samples[0] - samples[2], samples[1] - samples[2]
        point_gt, point_ours = o[0].mean() - o[2].mean(), o[1].mean() - o[2].mean()
        if point_gt > 0:
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = percentile_interval(point_ours / point_gt, np.where(gain_gt > 0, gain_ours / gain_gt, -np.inf))
            recovery = interval_cell(dataclasses.asdict(ratio), digits=2)
        else:
            recovery = "n/a (no GT gain)"
        print(f"| {backbone} | {group} | {rates[0].percent()} | {rates[1].percent()} | {rates[2].percent()} | "
              f"{difference_interval(o, 1, 2).percent(True)} | {difference_interval(o, 0, 1).percent(True)} | {recovery} |")
