"""The recipe choice for visible-target Meta-World (README, "Visible-target Meta-World: the recipe"), from the
per-episode records beside this file: `python docs/goal-reading/metaworld-recipe-validation/table.py`."""
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from gift_core.report import goal_information_summary  # noqa: E402
from gift_core.stats import average_intervals, difference_interval, paired_outcomes  # noqa: E402

HERE = Path(__file__).parent
BACKBONES = ["mini-openvla", "mini-cogact", "mini-pi0"]
GOAL_TASKS = ["reach-v3", "push-v3"]
ALL_TASKS = ["reach-v3", "button-press-topdown-v3", "drawer-open-v3", "push-v3"]


def cell(i, signed=False):
    return i.percent(signed)


print("| recipe | backbone | base | GIFT | twin | GIFT - twin, reach + push | GIFT - twin, 4 tasks | "
      "shuffled / true, reach + push, validation | held out |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
for recipe in sorted(p for p in HERE.iterdir() if p.is_dir()):
    for backbone in BACKBONES:
        runs = {v: json.loads((recipe / "evaluate" / f"{backbone}-{v}-metaworld-gt-42.json").read_text())["episodes"]
                for v in ("base", "gift", "baseline")}
        goal = paired_outcomes(list(runs.values()), "visual_matching", GOAL_TASKS)
        every = paired_outcomes(list(runs.values()), "visual_matching", ALL_TASKS)
        rates = average_intervals(goal)
        ratios = []
        for split in ("goal_info_validation", "goal_info_held_out"):
            result = json.loads((recipe / split / f"metaworld-{backbone}.json").read_text())["policies"]["gift"]
            g = goal_information_summary(result, "metaworld")["goal_dependent"]
            ratios.append(f"{g['estimate']:.3f} [{g['low']:.3f}, {g['high']:.3f}]")
        print(f"| {recipe.name} | {backbone} | {cell(rates[0])} | {cell(rates[1])} | {cell(rates[2])} | "
              f"{cell(difference_interval(goal, 1, 2), True)} | {cell(difference_interval(every, 1, 2), True)} | "
              f"{ratios[0]} | {ratios[1]} |")
