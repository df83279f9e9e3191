"""The chosen visible-target Meta-World recipe on the test seeds (README, "Visible-target Meta-World: the
recipe"), from the per-episode records beside this file: `python docs/goal-reading/metaworld-recipe-test/table.py`
(the 1500-step fine-tunes of session 23), or those of another folder laid out alike: `... table.py
docs/goal-reading/metaworld-recipe-test/3000-steps` (session 24's 3000-step fine-tunes on the same bases).
Every backbone with records here gets rows; per task (Wilson intervals), then reach + push and the four tasks
(paired bootstrap over seeds, as the report's averages and differences)."""
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from gift_core.report import interval_cell, goal_information_summary  # noqa: E402
from gift_core.stats import average_intervals, difference_interval, paired_outcomes, wilson  # noqa: E402

HERE = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent
POLICIES = ("base", "gift", "baseline")
GROUPS = {"reach-v3": ["reach-v3"], "button-press-topdown-v3": ["button-press-topdown-v3"],
          "drawer-open-v3": ["drawer-open-v3"], "push-v3": ["push-v3"],
          "reach + push": ["reach-v3", "push-v3"],
          "4 tasks": ["reach-v3", "button-press-topdown-v3", "drawer-open-v3", "push-v3"]}

print("| backbone | tasks | base | GIFT (GT goals) | twin (no goal) | GIFT - twin | GIFT - base |")
print("| --- | --- | --- | --- | --- | --- | --- |")
backbones = sorted({p.name.split("-base-")[0] for p in (HERE / "evaluate").glob("*-base-metaworld-gt-42.json")})
for backbone in backbones:
    runs = [json.loads((HERE / "evaluate" / f"{backbone}-{v}-metaworld-gt-42.json").read_text())["episodes"]
            for v in POLICIES]
    for group, tasks in GROUPS.items():
        paired = paired_outcomes(runs, "visual_matching", tasks)
        rates = average_intervals(paired)   # one task: Wilson, as the report's task cells
        if len(tasks) == 1:
            rates = [wilson(int(paired[i, 0].sum()), paired.shape[2]) for i in range(len(POLICIES))]
        print(f"| {backbone} | {group} | {rates[0].percent()} | {rates[1].percent()} | {rates[2].percent()} | "
              f"{difference_interval(paired, 1, 2).percent(True)} | {difference_interval(paired, 1, 0).percent(True)} |")
print()
print("| backbone | held-out shuffled / true, reach + push | all four tasks |")
print("| --- | --- | --- |")
for backbone in backbones:
    path = HERE / "goal_info_held_out" / f"metaworld-{backbone}.json"
    if path.exists():
        g = goal_information_summary(json.loads(path.read_text())["policies"]["gift"], "metaworld")
        print(f"| {backbone} | " + " | ".join(interval_cell(g[k], digits=3) for k in ("goal_dependent", "all")) + " |")
