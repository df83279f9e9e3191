# bench: diagnostic: reads a finished pipeline or trains for long, so `make bench` skips it; run it by hand
"""The goal-reading diagnosis ladder (docs/goal-reading.md, issue #21) on one task family: a tabletop family
(place_at_goal, move_near, ...) or a Meta-World task (reach-v3, push-v3: the target is drawn every seed).

Rungs, each on the same demos (train), held-out demos (goal information) and validation seeds (200000+:
goal information on their expert episodes, and closed-loop success with their GT goal images):
  probe     ridge regression of the target place (tabletop: xy; Meta-World: the task's goal xyz) from F_t, F_g
            and F_g - F_t (the policies' stride-16
            map), fitted on the train episodes, R^2 on held-out + validation;
  oracle    a base policy whose state holds the target (the ceiling of knowing the goal);
  scratch   a goal-conditioned policy (injector from the start), everything trained;
  base      the no-goal base policy (the pretrain stage's recipe);
  gift      GIFT as the paper specifies (Proj_g, injection, head trained) from base; and `baseline`, the
            no-goal continuation at the same budget; `gift_all`: GIFT with everything trained (a lever), and
            `baseline_all`, the no-goal continuation with everything trained;
  gift_lora GIFT plus peft LoRA (--lora-rank) on the trunk's attention and MLP, as the paper trains pi0.5 with LoRA
            on its VLM, and `baseline_lora`, its no-goal twin (LoRA merged into the trunk after training);
  gift_lr   GIFT with Proj_g and the injection layer at --injector-lr-scale times the head's learning rate (a
            departure from the paper, which has one rate), against the same `baseline`;
  anatomy   where each episode's cube ends (single-episode rollouts on the --split seeds): placed (success), on
            the right pad but not placed, nearest the right pad but off it, nearest a wrong pad, or not moved;
            for GIFT with GT and with another episode's goal, its no-goal twin, the scratch rung and the oracle;
            on a Meta-World task, where the moved point (reach-v3: the hand; push-v3: the puck) ends: its distance
            to the episode's target, and whether it ended nearer the target of the goal image shown than the
            other episode's (the shuffled partner's): 1/2 for a goal-blind policy
  table     the paper's rows on one recipe, paired on the --split seeds: base, the no-goal fine-tune, GIFT with GT,
            degraded (blur_noise) and another episode's goals, and the ablation variants of params.yaml
            (no_contrast, film, cross_attn, no_language), each with GT goals; differences with paired intervals.
Goal information = shuffled / true held-out action error (gift_core.goal_info) with its bootstrap interval;
the oracle's is the same with another episode's target in the state.

    nice -n 10 python bench/goal_ladder.py --family place_at_goal --train 60 --steps 500 --out /tmp/ladder

Choose a recipe on the validation seeds (--tune-seed N for more training runs of it, --pool to pool them), then
run it once with --split test (evaluate.seed_offset seeds; goal information stays on held-out and validation).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import time
from pathlib import Path

import numpy as np
import torch

from gift_core import goal_info
from gift_core.atomic import write_file
from gift_core.config import TrainParams, VariantParams, load_params
from gift_core.data.record import record_demos
from gift_core.editor.sources import blur_noise
from gift_core.evaluate import rollout_episodes
from gift_core.features import encode_episodes, episode_arrays
from gift_core.policies import load_policy, make_policy
from gift_core.sim.base import EpisodeSpec
from gift_core.sim.registry import get_benchmark, make_env
from gift_core.stats import Interval, difference_interval, ratio_interval, wilson
from gift_core.train import TRAIN_LOG, FrameDataset, finetune, fit, pretrain

GIFT = VariantParams(goal=True)
BASELINE = VariantParams(goal=False)
SEEDS = {"train": 0, "held_out": 50_000}   # validation and test: params.yaml's evaluate seed offsets
ABLATIONS = ("no_contrast", "film", "cross_attn", "no_language")


def trained(run_dir: Path) -> bool:
    """Whether a training run finished there (fit writes its log last)."""
    return (run_dir / TRAIN_LOG).exists()


def cached(path: Path, make):
    if path.exists():
        return pickle.loads(path.read_bytes())
    value = make()
    write_file(path, pickle.dumps(value))   # atomic: a ladder of another backbone may read it meanwhile
    return value


def benchmark_of(family: str) -> str:
    """The benchmark that has task family `family` (tabletop or metaworld)."""
    for name in ("tabletop", "metaworld"):
        if family in get_benchmark(name).task_names():
            return name
    raise ValueError(f"unknown task family {family!r}: neither a tabletop family nor a Meta-World task")


def targets(benchmark: str, family: str, episodes) -> np.ndarray:
    """Each episode's target place, read from the scene of its seed: tabletop the xy of goal_positions,
    Meta-World the task's goal position (xyz; the site reach-v3's hand or push-v3's puck must reach)."""
    from gift_core.sim.metaworld import MetaWorldEnv
    from gift_core.sim.tabletop.tasks import goal_positions

    env = make_env(benchmark, family, "visual_matching")
    target_of = ((lambda u: u._env._target_pos) if isinstance(env.unwrapped, MetaWorldEnv)
                 else (lambda u: next(iter(goal_positions(u).values()))))
    try:
        out = []
        for e in episodes:
            env.reset(seed=e.seed)
            out.append(np.array(target_of(env.unwrapped), np.float32))
        return np.stack(out)
    finally:
        env.close()


def ridge_r2(x_train, y_train, x_test, y_test, ridge: float = 1e3) -> float:
    mean, std = x_train.mean(0), x_train.std(0) + 1e-6
    x_train, x_test = (x_train - mean) / std, (x_test - mean) / std
    alpha = np.linalg.solve(x_train @ x_train.T + ridge * np.eye(len(x_train)), y_train - y_train.mean(0))
    predicted = x_test @ x_train.T @ alpha + y_train.mean(0)
    return float(1 - ((predicted - y_test) ** 2).sum() / ((y_test - y_train.mean(0)) ** 2).sum())


def with_target(episodes, xy: np.ndarray):
    """The episodes with the target xy appended to every state (the oracle's input)."""
    return [dataclasses.replace(e, states=np.concatenate([e.states, np.repeat(xy[i][None], len(e), 0)], 1))
            for i, e in enumerate(episodes)]


class TargetInState:
    """Rollout wrapper: the oracle policy sees obs["state"] + the episode's target xy (by seed)."""

    def __init__(self, policy, xy_of_seed: dict[int, np.ndarray]):
        self.policy, self.xy_of_seed, self.xy = policy, xy_of_seed, []

    def reset_episodes(self, instructions, goal_images, seeds):
        self.xy = [self.xy_of_seed[s] for s in seeds]
        self.policy.reset_episodes(instructions, [None] * len(seeds), seeds)

    def act_batch(self, observations):
        return self.policy.act_batch([None if o is None else {**o, "state": np.r_[o["state"], xy]}
                                      for o, xy in zip(observations, self.xy)])

    def reset_episode(self, instruction, goal_image=None, seed=0):
        self.reset_episodes([instruction], [goal_image], [seed])

    def act(self, obs):
        return self.act_batch([obs])[0]

    def needs_images(self):
        return self.policy.needs_images()


def oracle_information(policy, episodes, features, xy) -> dict:
    """Shuffled / true action error of the oracle: another same-task episode's target in the state."""
    partners = goal_info.shuffled_partners([e.task for e in episodes])
    sums = {}
    for name, order in (("true", list(range(len(episodes)))), ("shuffled", partners)):
        data = FrameDataset(with_target(episodes, xy[order]), features, policy.config.chunk_size)
        errors = goal_info.condition_errors(policy, data, data.goal_index, 0, 256)[0]
        owner = torch.repeat_interleave(torch.arange(len(episodes)), features.episode_lengths)
        sums[name] = torch.zeros(len(episodes)).index_add_(0, owner, errors).numpy()
    interval = ratio_interval(sums["shuffled"], sums["true"], [e.task for e in episodes])
    return {"true": float(sums["true"].sum()), "shuffled_over_true": dataclasses.asdict(interval)}


def success(policy, benchmark: str, family: str, episodes, goals: list | None, run: bool = True) -> dict:
    """Closed-loop success on the seeds of `episodes` (expert episodes), with `goals` (None: no goal)."""
    if not run:
        return {"successes": None, "trials": 0}
    specs = [EpisodeSpec(benchmark, family, "visual_matching", e.seed) for e in episodes]
    goal_map = None if goals is None else {s.key: g for s, g in zip(specs, goals)}
    results, _ = rollout_episodes(policy, specs, goal_map, envs_per_worker=len(specs))
    wins = sum(r.success for r in results)
    return {"successes": wins, "trials": len(results), "wilson": dataclasses.asdict(wilson(wins, len(results))),
            "by_seed": {str(r.seed): bool(r.success) for r in results}}


def merged_rung(new: dict, earlier: dict | None) -> dict:
    """A rung's record re-run: `new`, with the success records of `earlier` where `new` rolled nothing out
    (--no-success), so that a goal-information re-run does not erase the rollouts recorded before."""
    if not isinstance(earlier, dict) or not isinstance(new, dict):
        return new
    return {k: earlier[k] if isinstance(v, dict) and v.get("trials") == 0 and isinstance(earlier.get(k), dict)
            else v for k, v in new.items()}


OUTCOMES = ("placed", "on the pad, not placed", "right pad, off it", "wrong pad", "not moved")


def cube_outcome(env, seed: int) -> str:
    """Where a place_at_goal episode's cube ended, against the pads (its start: a fresh reset of the seed)."""
    from gift_core.sim.tabletop import scene
    from gift_core.sim.tabletop.tasks import SUCCESS

    u = env.unwrapped
    task, cube = u.task, u.object_pos(u.task.target)[:2]
    success = SUCCESS[task.family](u, task)
    distance = {m: float(np.linalg.norm(cube - u.fixture_pos(m)[:2])) for m in u.family.layout.marker_names}
    nearest = min(distance, key=distance.get)
    env.reset(seed=seed)
    moved = float(np.linalg.norm(cube - u.object_pos(task.target)[:2]))
    if success:
        return OUTCOMES[0]
    if moved < 0.03:
        return OUTCOMES[4]
    if nearest != task.reference:
        return OUTCOMES[3]
    return OUTCOMES[1] if distance[nearest] < scene.MARKER_RADIUS else OUTCOMES[2]


def anatomy(policy, benchmark: str, family: str, episodes, goals: list | None) -> dict:
    """cube_outcome of single-episode rollouts on the seeds of `episodes`, with `goals` (None: no goal)."""
    from gift_core.evaluate import rollout

    outcomes = {}
    for i, e in enumerate(episodes):
        spec = EpisodeSpec(benchmark, family, "visual_matching", e.seed)
        rollout(policy, spec, None if goals is None else goals[i],
                inspect=lambda env, seed=e.seed: outcomes.__setitem__(str(seed), cube_outcome(env, seed)))
    counts = {name: sum(o == name for o in outcomes.values()) for name in OUTCOMES}
    return {"counts": counts, "by_seed": outcomes}


def moved_point(env) -> np.ndarray:
    """What a Meta-World task moves to its target: reach-v3 the hand (its success test), else the object."""
    u = env.unwrapped._env
    return np.array(u.tcp_center if env.unwrapped.task == "reach-v3" else u._get_pos_objects()[:3])


def metaworld_anatomy(policy, benchmark: str, family: str, episodes, goals: list | None, shown: np.ndarray,
                      other: np.ndarray) -> dict:
    """Where each Meta-World episode's moved point ends (single-episode rollouts on the seeds of `episodes`):
    its distance to the episode's own target, and whether it is nearer `shown[i]` (the target of the goal image
    given) than `other[i]`."""
    from gift_core.evaluate import rollout

    by_seed = {}
    for i, e in enumerate(episodes):
        def inspect(env, i=i, seed=e.seed):
            point = moved_point(env)
            by_seed[str(seed)] = {"distance": float(np.linalg.norm(point - env.unwrapped._env._target_pos)),
                                  "nearer_shown": bool(np.linalg.norm(point - shown[i])
                                                       < np.linalg.norm(point - other[i]))}
        rollout(policy, EpisodeSpec(benchmark, family, "visual_matching", e.seed),
                None if goals is None else goals[i], inspect=inspect)
    distances = [r["distance"] for r in by_seed.values()]
    return {"median_distance": float(np.median(distances)),
            "nearer_shown": float(np.mean([r["nearer_shown"] for r in by_seed.values()])), "by_seed": by_seed}


def paired_outcomes(runs_by_policy: list[list[dict]]) -> np.ndarray:
    """(policies, runs, seeds) outcomes of `success` records, on the seeds every record ran; runs are the strata."""
    records = [r for runs in runs_by_policy for r in runs]
    seeds = sorted(set.intersection(*(set(r["by_seed"]) for r in records)), key=int)
    return np.array([[[r["by_seed"][s] for s in seeds] for r in runs] for runs in runs_by_policy], dtype=float)


def paired_difference(a: dict, b: dict) -> dict:
    """Success of a minus b on the seeds both ran, with the paired bootstrap interval, wins and losses."""
    outcomes = paired_outcomes([[a], [b]])
    wins, losses = int((outcomes[0] > outcomes[1]).sum()), int((outcomes[0] < outcomes[1]).sum())
    return {"trials": outcomes.shape[2], "difference": dataclasses.asdict(difference_interval(outcomes, 0, 1)),
            "wins": wins, "losses": losses}


def pooled(paths: list[Path], names: list[str] | None = None) -> None:
    """The first of `names` (default: GIFT, against the no-goal fine-tune; a table's rows) minus each other over
    several training runs (ladder JSONs of one recipe and split): every run a stratum of the paired bootstrap,
    so the estimate is the mean over runs. A name with @shuffled is that rung with another episode's goal.
    The runs are taken in the order of their --tune-seed, then path: the bootstrap's draws follow the strata's
    order, so the interval does not depend on the order the files are given in."""
    runs = [json.loads(p.read_text()) for p in paths]
    runs = [run for _, _, run in sorted(((int(r.get("args", {}).get("tune_seed", 0)), str(p), r)
                                          for p, r in zip(paths, runs)), key=lambda t: t[:2])]

    def rows_of(run):
        if "table" in run and not names:   # GIFT first: the row the others are compared with
            table = run["table"]["rows"]
            return {"gift": table["gift"], **table}
        table = run.get("table", {}).get("rows", {})

        def row(n):   # a rung's record, else the same rollouts in the run's table
            rung, shuffled = n.split("@")[0], n.endswith("@shuffled")
            if rung in run and (not shuffled or "success_shuffled_goal" in run[rung]):
                return run[rung]["success_shuffled_goal" if shuffled else "success"]
            return table[n]

        return {n: row(n) for n in names or ("gift", "baseline")}

    rows = [rows_of(r) for r in runs]
    names = [n for n in rows[0] if all(n in r for r in rows)]
    outcomes = paired_outcomes([[r[n] for r in rows] for n in names])
    print(f"{len(paths)} runs x {outcomes.shape[2]} paired seeds")
    for i, name in enumerate(names):
        print(f"{name:20s} {100 * outcomes[i].mean():5.1f}%  per run {[int(x) for x in outcomes[i].sum(1)]}")
    for name in names[1:]:
        d = difference_interval(outcomes, 0, names.index(name))
        print(f"{names[0]} - {name:20s} {d.percent(signed=True)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--family", default="place_at_goal")
    parser.add_argument("--benchmark", help="the benchmark of --family (default: the tabletop or metaworld, whichever "
                        "has it); e.g. metaworld_goal_hidden, Meta-World with the goal site hidden")
    parser.add_argument("--backbone", default="mini-cogact")
    parser.add_argument("--train", type=int, default=60)
    parser.add_argument("--tune-train", type=int, default=0, help="fine-tune demos (default: --train); seeds 0.., "
                        "a superset of the base's")
    parser.add_argument("--tune-fresh", type=int, default=0, help="fine-tune on this many demos the base never saw "
                        "(the seeds after its --train), instead of the base's own demos")
    parser.add_argument("--held-out", type=int, default=12)
    parser.add_argument("--trials", type=int, default=12)
    parser.add_argument("--split", choices=("validation", "test"), default="validation",
                        help="the seeds closed-loop success runs on: validation (200000+, to choose a recipe) or "
                             "test (evaluate.seed_offset 100000+, once, for the chosen one)")
    parser.add_argument("--no-success", dest="trials_success", action="store_false",
                        help="goal information only: no closed-loop rollouts (the costly part)")
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--tune-seed", type=int, default=0, help="seed of the fine-tunes (the injector's init and "
                        "the batch order): a second training run of the same recipe")
    parser.add_argument("--rungs", default="probe,base,gift,baseline,gift_all,scratch,oracle")
    parser.add_argument("--lora-rank", type=int, default=8, help="gift_lora: LoRA rank on the trunk")
    parser.add_argument("--injector-lr-scale", type=float, default=10.0, help="gift_lr: the injector's learning "
                        "rate over the head's")
    parser.add_argument("--out", type=Path, default=Path("/tmp/ladder"))
    parser.add_argument("--pool", type=Path, nargs="+", help="print GIFT's paired differences pooled over these "
                        "ladder JSONs (training runs of one recipe and split) and exit")
    parser.add_argument("--pool-rows", help="with --pool: the rungs to pool, the first compared against each other "
                        "(e.g. gift_lora8,baseline_lora8,gift@shuffled); default gift,baseline or a table's rows")
    args = parser.parse_args()
    if args.pool:
        return pooled(args.pool, args.pool_rows.split(",") if args.pool_rows else None)
    torch.set_num_threads(1)
    params = load_params()
    seeds = {**SEEDS, "validation": params.evaluate.validation_seed_offset, "test": params.evaluate.seed_offset}
    tune_n = args.tune_train or args.train
    benchmark = args.benchmark or benchmark_of(args.family)
    label = args.family if benchmark in ("tabletop", "metaworld") else f"{benchmark}-{args.family}"   # names the caches
    out = args.out / f"{label}-{args.train}-{args.backbone}"
    out.mkdir(parents=True, exist_ok=True)
    rungs = args.rungs.split(",")
    if "anatomy" in rungs and benchmark == "tabletop" and args.family != "place_at_goal":
        parser.error("--rungs anatomy reads where place_at_goal's cube or a Meta-World task's moved point ended: "
                     "it needs --family place_at_goal or a Meta-World task")
    sizes = {"train": args.train, "held_out": args.held_out, "validation": args.trials, args.split: args.trials}
    if args.tune_fresh and args.tune_train:
        parser.error("--tune-fresh and --tune-train are two choices of the fine-tune's demos: give one")
    if args.tune_fresh:   # recorded under their own name: seeds train..train+N-1
        sizes["fresh"] = args.tune_fresh
        seeds["fresh"] = seeds["train"] + args.train
    elif tune_n != args.train:
        sizes["tune"] = tune_n
        seeds["tune"] = seeds["train"]
    stem = {name: f"{label}-{name}-{n}" + (f"-from{seeds[name]}" if name == "fresh" else "")
            for name, n in sizes.items()}
    sets = {name: cached(args.out / f"{stem[name]}.pkl",
                         lambda name=name, n=n: list(record_demos(benchmark, [args.family], setting="visual_matching",
                                                                  episodes_per_task=n, image_size=128,
                                                                  seed=seeds[name])))
            for name, n in sizes.items()}
    features = {name: cached(args.out / f"{stem[name]}.features.pkl", lambda name=name: encode_episodes(sets[name]))
                for name in sizes}
    xy = {name: targets(benchmark, args.family, episodes) for name, episodes in sets.items()}
    started = time.perf_counter()
    demos = f"fresh{args.tune_fresh}" if args.tune_fresh else f"{tune_n}demos"
    tag = f"e{args.epochs}-{demos}-{args.steps}" + (f"-seed{args.tune_seed}" if args.tune_seed else "")
    report_path = out / f"ladder-{tag}{'-test' if args.split == 'test' else ''}.json"
    report = json.loads(report_path.read_text()) if report_path.exists() else {}
    report["args"] = {k: str(v) for k, v in vars(args).items()}

    if "probe" in rungs:   # F_t is the first frame, F_g the last (the GT goal)
        def maps(name):
            f, c = features[name], features[name].image_features.float()
            first, last = c[f.episode_starts].flatten(1).numpy(), c[[f.goal_frame(e) for e in range(len(f.episode_lengths))]].flatten(1).numpy()
            return {"F_t": first, "F_g": last, "F_g - F_t": last - first}
        train_maps = maps("train")
        test_maps = {k: np.concatenate([maps("held_out")[k], maps("validation")[k]]) for k in train_maps}
        y_test = np.concatenate([xy["held_out"], xy["validation"]])
        report["probe_r2"] = {k: ridge_r2(train_maps[k], xy["train"], test_maps[k], y_test) for k in train_maps}
        print("probe R^2", report["probe_r2"], flush=True)

    train_params = TrainParams(epochs=args.epochs, batch_size=64, lr=3e-4, checkpoint_every=100)
    tune = next(name for name in ("fresh", "tune", "train") if name in sets)
    tune_params = TrainParams(epochs=1, steps=args.steps, batch_size=32, lr=3e-4, checkpoint_every=100)
    evaluation = sets[args.split]
    goal_images = [e.goal_image for e in evaluation]
    xy_of_seed = {e.seed: xy[args.split][i] for i, e in enumerate(evaluation)}   # the oracle's target, by seed
    shuffled_goals = [goal_images[p] for p in goal_info.shuffled_partners([e.task for e in evaluation])]

    def info(policy):
        return {split: {k: v for k, v in goal_info.goal_information(policy, sets[split], features[split]).items()
                        if k in ("true", "shuffled", "no_info", "ratios", "episodes", "shuffled_within_task")}
                for split in ("held_out", "validation")}

    def record(name, result):   # into the recipe's JSON, beside the rungs other runs of it recorded (re-read:
        report[name] = merged_rung(result, report.get(name))   # two ladders of one recipe may run at once)
        print(name, json.dumps(result), f"[{time.perf_counter() - started:.0f} s]", flush=True)
        on_disk = json.loads(report_path.read_text()) if report_path.exists() else {}
        report.update({k: v for k, v in on_disk.items() if k not in report})
        write_file(report_path, json.dumps(report, indent=1))

    def tuned(variant, name):   # a fine-tune of the base, reused when its run finished before
        if not trained(out / name):
            finetune(out / f"base-e{args.epochs}", variant, sets[tune], features[tune], tune_params, out / name,
                     seed=args.tune_seed, progress=False)
        return load_policy(out / name)

    scratch_dir = out / (f"scratch-e{args.epochs}" + (f"-seed{args.tune_seed}" if args.tune_seed else ""))
    need_base = {"base", "gift", "baseline", "gift_all", "gift_lora", "gift_lr", "table", "anatomy"} & set(rungs)
    if need_base:
        if not trained(out / f"base-e{args.epochs}"):
            pretrain(args.backbone, sets["train"], features["train"], train_params, out / f"base-e{args.epochs}", progress=False)
        base = load_policy(out / f"base-e{args.epochs}")
        if "base" in rungs and args.trials_success:
            record("base", {"success": success(base, benchmark, args.family, evaluation, None, args.trials_success)})
    if "gift" in rungs:
        gift = tuned(GIFT, f"gift-{tag}")
        record("gift", {"goal_information": info(gift),
                        "success": success(gift, benchmark, args.family, evaluation, goal_images, args.trials_success),
                        "success_shuffled_goal": success(gift, benchmark, args.family, evaluation, shuffled_goals, args.trials_success)})
    if "baseline" in rungs:
        record("baseline", {"success": success(tuned(BASELINE, f"baseline-{tag}"), benchmark, args.family,
                                               evaluation, None, args.trials_success)})
        if "gift" in report and args.trials_success:
            record("gift_minus_baseline", paired_difference(report["gift"]["success"], report["baseline"]["success"]))

    def tuned_lever(name, use_goals, trainable_of):   # a fine-tune of the base with its own trainable set
        run_dir = out / f"{name}-{tag}"
        if not trained(run_dir):
            torch.manual_seed(args.tune_seed)
            policy = load_policy(out / f"base-e{args.epochs}")
            policy = policy.with_goal_injection() if use_goals else policy
            fit(policy, trainable_of(policy), FrameDataset(sets[tune], features[tune], policy.config.chunk_size),
                epochs=tune_params.epochs, steps=tune_params.steps, batch_size=tune_params.batch_size,
                lr=tune_params.lr, out_dir=run_dir, use_goals=use_goals, seed=args.tune_seed,
                checkpoint_every=tune_params.checkpoint_every,
                finalize=lambda p: p.merge_trunk_lora())   # without LoRA: a no-op
        return load_policy(run_dir)

    def record_lever(name, policy, use_goals):
        record(name, {**({"goal_information": info(policy)} if use_goals else {}),
                      "success": success(policy, benchmark, args.family, evaluation, goal_images if use_goals else None,
                                         args.trials_success),
                      **({"success_shuffled_goal": success(policy, benchmark, args.family, evaluation, shuffled_goals,
                                                           args.trials_success)} if use_goals else {})})

    if "gift_all" in rungs:   # lever: what trains (everything, as a full fine-tune), and its no-goal twin
        for name, use_goals in (("gift_all", True), ("baseline_all", False)):
            record_lever(name, tuned_lever(name, use_goals, lambda p: list(p.parameters())), use_goals)
        if args.trials_success:
            record("gift_all_minus_baseline_all", paired_difference(report["gift_all"]["success"],
                                                                    report["baseline_all"]["success"]))
    if "gift_lora" in rungs:  # lever: LoRA on the trunk (the paper's pi0.5 recipe), and its no-goal twin
        for name, use_goals in ((f"gift_lora{args.lora_rank}", True), (f"baseline_lora{args.lora_rank}", False)):
            record_lever(name, tuned_lever(name, use_goals, lambda p: p.freeze_for_finetune()
                                           + p.add_trunk_lora(args.lora_rank)), use_goals)
        if args.trials_success:
            record(f"gift_lora{args.lora_rank}_minus_baseline_lora{args.lora_rank}", paired_difference(
                report[f"gift_lora{args.lora_rank}"]["success"], report[f"baseline_lora{args.lora_rank}"]["success"]))
    if "gift_lr" in rungs:    # lever (a departure): the injector at its own, larger learning rate
        name = f"gift_lr{args.injector_lr_scale:g}"

        def injector_faster(policy):
            policy.freeze_for_finetune()
            injector = [p for k in ("proj_g", "injection") for p in policy.gift_parameter_groups()[k]]
            return [{"params": injector, "lr": 3e-4 * args.injector_lr_scale},
                    {"params": policy.gift_parameter_groups()["action_head"]}]

        record_lever(name, tuned_lever(name, True, injector_faster), True)
        if args.trials_success and "baseline" in report:
            record(f"{name}_minus_baseline", paired_difference(report[name]["success"], report["baseline"]["success"]))
    if "scratch" in rungs:    # goal-conditioned from the start, everything trained, the pretrain budget
        if not trained(scratch_dir):   # --tune-seed: another training run of it (init and batch order)
            torch.manual_seed(args.tune_seed)
            states, actions = episode_arrays(sets["train"])
            policy = make_policy(args.backbone, state_dim=states.shape[1])
            policy.set_normalization(states, actions)
            policy = policy.with_goal_injection()
            data = FrameDataset(sets["train"], features["train"], policy.config.chunk_size)
            fit(policy, list(policy.parameters()), data, epochs=args.epochs, batch_size=64, lr=3e-4,
                out_dir=scratch_dir, use_goals=True, seed=args.tune_seed, checkpoint_every=100)
        policy = load_policy(scratch_dir)
        record("scratch", {"goal_information": info(policy),
                           "success": success(policy, benchmark, args.family, evaluation, goal_images, args.trials_success),
                           "success_shuffled_goal": success(policy, benchmark, args.family, evaluation, shuffled_goals,
                                                            args.trials_success)})
    if "table" in rungs:
        variants = params.variants
        rows = {"base": success(base, benchmark, args.family, evaluation, None),
                "baseline": success(tuned(BASELINE, f"baseline-{tag}"), benchmark, args.family, evaluation, None)}
        gift = tuned(GIFT, f"gift-{tag}")
        rows["gift"] = success(gift, benchmark, args.family, evaluation, goal_images)
        rows["gift@degraded"] = success(gift, benchmark, args.family, evaluation,
                                        [blur_noise(g, e.seed) for g, e in zip(goal_images, evaluation)])
        rows["gift@shuffled"] = success(gift, benchmark, args.family, evaluation, shuffled_goals)
        for name in ABLATIONS:
            rows[name] = success(tuned(variants[name], f"{name}-{tag}"), benchmark, args.family, evaluation, goal_images)
        pairs = [("gift", "baseline"), ("gift", "base"), ("gift", "gift@degraded"), ("gift", "gift@shuffled"),
                 *(("gift", name) for name in ABLATIONS), *((name, "baseline") for name in ABLATIONS)]
        record("table", {"split": args.split, "rows": rows,
                         "differences": {f"{a} - {b}": paired_difference(rows[a], rows[b]) for a, b in pairs}})
        for name, row in rows.items():
            print(f"{name:14s} {row['successes']:3d}/{row['trials']}", flush=True)
        for name, d in report["table"]["differences"].items():
            print(f"{name:28s} {Interval(**d['difference']).percent(signed=True)}  wins {d['wins']} losses {d['losses']}",
                  flush=True)
    if "oracle" in rungs:     # target xy in the state, no goal image
        oracle_train = with_target(sets["train"], xy["train"])
        if not trained(out / f"oracle-e{args.epochs}"):
            pretrain(args.backbone, oracle_train, features["train"], train_params, out / f"oracle-e{args.epochs}",
                     progress=False)
        oracle = load_policy(out / f"oracle-e{args.epochs}")
        record("oracle", {"goal_information": {split: oracle_information(oracle, sets[split], features[split], xy[split])
                                               for split in ("held_out", "validation")},
                          "success": success(TargetInState(oracle, xy_of_seed), benchmark, args.family, evaluation, None, args.trials_success)})
    if "anatomy" in rungs:    # where the cube ends, for the policies this recipe trained (and scratch, oracle)
        gift = tuned(GIFT, f"gift-{tag}")
        policies = {"gift": (gift, goal_images), "gift@shuffled": (gift, shuffled_goals),
                    "baseline": (tuned(BASELINE, f"baseline-{tag}"), None)}
        if trained(scratch_dir):
            policies["scratch"] = (load_policy(scratch_dir), goal_images)
        if trained(out / f"oracle-e{args.epochs}"):
            policies["oracle"] = (TargetInState(load_policy(out / f"oracle-e{args.epochs}"), xy_of_seed), None)
        if benchmark == "tabletop":
            found = {name: anatomy(policy, benchmark, args.family, evaluation, goals) for name, (policy, goals) in policies.items()}
            record("anatomy", found)
            print(f"{'':14s}" + "".join(f"{o:>24s}" for o in OUTCOMES))
            for name, row in found.items():
                print(f"{name:14s}" + "".join(f"{row['counts'][o]:24d}" for o in OUTCOMES), flush=True)
            return
        seed_suffix = f"-seed{args.tune_seed}" if args.tune_seed else ""
        for name in (f"gift_lora{args.lora_rank}", f"baseline_lora{args.lora_rank}"):   # the LoRA lever at any budget
            for run_dir in sorted(out.glob(f"{name}-e{args.epochs}-{demos}-*")):
                steps = run_dir.name.removeprefix(f"{name}-e{args.epochs}-{demos}-").removesuffix(seed_suffix)
                if steps.isdigit() and trained(run_dir):
                    policies[f"{name}-{steps}"] = (load_policy(run_dir), goal_images if name.startswith("gift") else None)
        own = xy[args.split]
        partner = own[goal_info.shuffled_partners([e.task for e in evaluation])]
        found = {name: metaworld_anatomy(policy, benchmark, args.family, evaluation, goals, *((partner, own) if name.endswith(
                 "@shuffled") else (own, partner))) for name, (policy, goals) in policies.items()}
        record("anatomy", found)
        print(f"{'':20s} {'median distance to its target':>30s} {'nearer the shown goal':>22s}")
        for name, row in found.items():
            print(f"{name:20s} {100 * row['median_distance']:27.1f} cm {100 * row['nearer_shown']:21.0f}%", flush=True)


if __name__ == "__main__":
    main()
