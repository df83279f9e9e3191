# The experiment matrix. Every command is `python -m tasks.cli run-stage NAME ...`; the stage bodies
# live in tasks/<module>.py (see tasks/cli.py STAGES) over the library in gift_core/.
# Per benchmark (params `benchmarks`): demos -> split -> frozen features -> base policies -> fine-tunes.
# Shared: the goal editor (trained on every benchmark's triples) and the goal cache.
# A stage's code deps: every project module its tasks/ module can import (tests/test_stage_deps.py checks).
vars:
  - params.yaml

stages:
  make_dataset:
    foreach: ${benchmarks}
    do:
      cmd: python -m tasks.cli run-stage make_dataset --benchmark ${key}
      deps:
        - gift_core/sim
        - gift_core/data
        - tasks/make_dataset.py
      params:
        - dataset
        - benchmarks.${key}.task_families
        - benchmarks.${key}.demos          # not its budgets: a fine-tune budget change records nothing again
      outs:
        - data/datasets/${key}
        - metrics/make_dataset/${key}.json: {cache: false}

  split:
    foreach: ${benchmarks}
    do:
      cmd: python -m tasks.cli run-stage split --benchmark ${key}
      deps:
        - data/datasets/${key}
        - gift_core/data
        - tasks/split.py
      params:
        - dataset.seed
        - dataset.train_fraction
      outs:
        - data/split/${key}
        - metrics/split/${key}.json: {cache: false}

  features:
    foreach: ${benchmarks}
    do:
      cmd: python -m tasks.cli run-stage features --benchmark ${key}
      deps:
        - data/datasets/${key}
        - data/split/${key}
        - gift_core/data
        - gift_core/encoders.py
        - gift_core/features.py
        - tasks/features.py
      outs:
        - data/features/${key}

  editor_pretrain:
    cmd: python -m tasks.cli run-stage editor_pretrain
    deps:
      - data/split
      - gift_core/data
      - gift_core/editor
      - tasks/editor.py
    params:
      - editor.excluded_benchmarks   # whose triples it leaves out
      - editor.base
      - editor.resolution
      - editor.pretrain
      - seed
    outs:
      - models/editor/base
      - metrics/editor_pretrain/base.json: {cache: false}

  editor_lora:
    cmd: python -m tasks.cli run-stage editor_lora
    deps:
      - data/split
      - models/editor/base
      - gift_core/data
      - gift_core/editor
      - tasks/editor.py
    params:
      - editor
      - seed
    outs:
      - models/editor/lora
      - metrics/editor_lora/lora.json: {cache: false}

  editor_susie:
    cmd: python -m tasks.cli run-stage editor_susie
    deps:
      - data/split
      - models/editor/base
      - gift_core/data
      - gift_core/editor
      - tasks/editor.py
    params:
      - editor.excluded_benchmarks   # whose triples it leaves out
      - editor.resolution
      - editor.steps
      - editor.susie
      - seed
    outs:
      - models/editor/susie
      - metrics/editor_susie/susie.json: {cache: false}

  # ours_filtered's candidate scorer, on every benchmark's training triples (frozen MobileNetV2 features)
  goal_scorer:
    cmd: python -m tasks.cli run-stage goal_scorer
    deps:
      - data/split
      - gift_core/encoders.py
      - tasks/goals.py
      - gift_core/data
      - gift_core/editor
      - gift_core/evaluate.py
      - gift_core/goals.py
      - gift_core/injection.py
      - gift_core/policies
      - gift_core/sim
      - lerobot_policy_gift
      - tasks/editor.py
      - tasks/evaluate.py
    params:
      - editor.excluded_benchmarks   # whose triples it leaves out
      - goals.filter
      - seed
    outs:
      - models/editor/scorer
      - metrics/goal_scorer/scorer.json: {cache: false}

  goals:
    foreach: ${goals.sources}
    do:
      cmd: python -m tasks.cli run-stage goals --source ${item} --seed ${goals.seed}
      deps:
        - models/editor/lora
        - models/editor/susie
        - models/editor/scorer
        - gift_core/data
        - gift_core/editor
        - gift_core/encoders.py
        - gift_core/evaluate.py
        - gift_core/goals.py
        - gift_core/injection.py
        - gift_core/policies
        - gift_core/sim
        - lerobot_policy_gift
        - tasks/editor.py
        - tasks/evaluate.py
        - tasks/goals.py
      params:
        - editor
        - goals
        - benchmarks
        - evaluate
        - goal_quality.benchmark
        - goal_quality.setting
        - ablations.benchmark
        - ablations.setting
        - ablations.goal_sources
        - dataset.image_size
      outs:
        - goals/index/${item}-${goals.seed}.json
        - goals/cache/${item}-${goals.seed}:
            persist: true   # content-addressed: a rerun reuses every entry still valid
        - metrics/goals/${item}-${goals.seed}.json: {cache: false}

  goals_seed:
    foreach: ${goals.extra_seeds}
    do:
      cmd: python -m tasks.cli run-stage goals --source ${goals.seed_source} --seed ${item}
      deps:
        - models/editor/lora
        - models/editor/scorer
        - gift_core/data
        - gift_core/editor
        - gift_core/encoders.py
        - gift_core/evaluate.py
        - gift_core/goals.py
        - gift_core/injection.py
        - gift_core/policies
        - gift_core/sim
        - lerobot_policy_gift
        - tasks/editor.py
        - tasks/evaluate.py
        - tasks/goals.py
      params:
        - editor
        - goals
        - benchmarks
        - evaluate
        - goal_quality.benchmark
        - goal_quality.setting
        - dataset.image_size
      outs:
        - goals/index/${goals.seed_source}-${item}.json
        - goals/cache/${goals.seed_source}-${item}:
            persist: true
        - metrics/goals/${goals.seed_source}-${item}.json: {cache: false}

  edit_quality:
    cmd: python -m tasks.cli run-stage edit_quality
    deps:
      - data/split/${goal_quality.benchmark}
      - data/datasets/${goal_quality.benchmark}
      - models/editor/lora
      - models/editor/susie
      - models/editor/scorer
      - models/policies/${goal_quality.benchmark}/${goal_quality.backbone}-gift   # the functional column's reader
      - gift_core/quality.py
      - gift_core/goal_info.py
      - gift_core/editor
      - gift_core/data
      - gift_core/encoders.py
      - gift_core/evaluate.py
      - gift_core/goals.py
      - gift_core/injection.py
      - gift_core/policies
      - gift_core/sim
      - lerobot_policy_gift
      - tasks/editor.py
      - tasks/evaluate.py
      - tasks/goals.py
      - tasks/edit_quality.py
      - gift_core/features.py
      - gift_core/hardware.py
      - gift_core/stats.py
      - gift_core/train.py
    params:
      - editor
      - goals
      - goal_quality.benchmark
      - goal_quality.backbone
      - seed
    outs:
      - reports/goal_grids
      - metrics/edit_quality/quality.json: {cache: false}

  pretrain:
    matrix:
      backbone: ${backbones}
      benchmark: ${evaluate.benchmarks}
    cmd: python -m tasks.cli run-stage pretrain --backbone ${item.backbone} --benchmark ${item.benchmark}
    deps:
      - data/datasets/${item.benchmark}   # lerobot backbones train on the images
      - data/features/${item.benchmark}
      - data/split/${item.benchmark}
      - gift_core/data
      - gift_core/encoders.py
      - gift_core/features.py
      - gift_core/injection.py
      - gift_core/policies
      - gift_core/hardware.py
      - gift_core/train.py
      - lerobot_policy_gift
      - tasks/features.py
      - tasks/policy.py
    params:
      - pretrain
      - benchmarks.${item.benchmark}.pretrain   # its own budget keys, not its fine-tune's
      - backbone_init
      - seed
    outs:
      - models/policies/${item.benchmark}/${item.backbone}-base
      - metrics/pretrain/${item.benchmark}-${item.backbone}.json: {cache: false}
      - metrics/pretrain/${item.benchmark}-${item.backbone}-loss.csv: {cache: false}

  finetune:
    matrix:
      backbone: ${backbones}
      variant: ${finetune.variants}
      benchmark: ${evaluate.benchmarks}
    cmd: >-
      python -m tasks.cli run-stage finetune --backbone ${item.backbone} --variant ${item.variant}
      --benchmark ${item.benchmark}
    deps:
      - models/policies/${item.benchmark}/${item.backbone}-base
      - data/datasets/${item.benchmark}
      - data/features/${item.benchmark}
      - data/split/${item.benchmark}
      - gift_core/data
      - gift_core/encoders.py
      - gift_core/features.py
      - gift_core/injection.py
      - gift_core/policies
      - gift_core/hardware.py
      - gift_core/train.py
      - lerobot_policy_gift
      - tasks/features.py
      - tasks/policy.py
    params:
      - finetune
      - benchmarks.${item.benchmark}.finetune   # its own budget keys
      - variants.${item.variant}
      - seed
    outs:
      - models/policies/${item.benchmark}/${item.backbone}-${item.variant}
      - metrics/finetune/${item.benchmark}-${item.backbone}-${item.variant}.json: {cache: false}
      - metrics/finetune/${item.benchmark}-${item.backbone}-${item.variant}-loss.csv: {cache: false}

  finetune_ablation:
    foreach: ${ablations.variants}
    do:
      cmd: >-
        python -m tasks.cli run-stage finetune --backbone ${ablations.backbone} --variant ${item}
        --benchmark ${ablations.benchmark}
      deps:
        - models/policies/${ablations.benchmark}/${ablations.backbone}-base
        - data/features/${ablations.benchmark}
        - data/split/${ablations.benchmark}
        - gift_core/data
        - gift_core/encoders.py
        - gift_core/features.py
        - gift_core/injection.py
        - gift_core/policies
        - gift_core/hardware.py
        - gift_core/train.py
        - lerobot_policy_gift
        - tasks/features.py
        - tasks/policy.py
      params:
        - finetune
        - benchmarks.${ablations.benchmark}.finetune
        - variants.${item}
        - seed
      outs:
        - models/policies/${ablations.benchmark}/${ablations.backbone}-${item}
        - metrics/finetune/${ablations.benchmark}-${ablations.backbone}-${item}.json: {cache: false}
        - metrics/finetune/${ablations.benchmark}-${ablations.backbone}-${item}-loss.csv: {cache: false}

  # further training runs of GIFT and its twin (params extra_training_seeds; none by default): the same base,
  # fine-tuned again at another seed; the report's training-runs table pools them with the main run
  finetune_training_run:
    matrix:
      backbone: ${backbones}
      variant: ${finetune.variants}
      benchmark: ${evaluate.benchmarks}
      training_seed: ${extra_training_seeds}
    cmd: >-
      python -m tasks.cli run-stage finetune --backbone ${item.backbone} --variant ${item.variant}
      --benchmark ${item.benchmark} --training-seed ${item.training_seed}
    deps:
      - models/policies/${item.benchmark}/${item.backbone}-base
      - data/datasets/${item.benchmark}
      - data/features/${item.benchmark}
      - data/split/${item.benchmark}
      - gift_core/data
      - gift_core/encoders.py
      - gift_core/features.py
      - gift_core/injection.py
      - gift_core/policies
      - gift_core/hardware.py
      - gift_core/train.py
      - lerobot_policy_gift
      - tasks/features.py
      - tasks/policy.py
    params:
      - finetune
      - benchmarks.${item.benchmark}.finetune
      - variants.${item.variant}
    outs:
      - models/policies/${item.benchmark}/${item.backbone}-${item.variant}-seed${item.training_seed}
      - metrics/finetune/${item.benchmark}-${item.backbone}-${item.variant}-seed${item.training_seed}.json: {cache: false}
      - metrics/finetune/${item.benchmark}-${item.backbone}-${item.variant}-seed${item.training_seed}-loss.csv: {cache: false}

  # main results: every backbone x policy x benchmark, in every setting, goals from evaluate.goal_source
  evaluate:
    matrix:
      backbone: ${backbones}
      policy: ${evaluate.policies}
      benchmark: ${evaluate.benchmarks}
    cmd: >-
      python -m tasks.cli run-stage evaluate --backbone ${item.backbone} --variant ${item.policy}
      --benchmark ${item.benchmark} --source ${evaluate.goal_source} --seed ${goals.seed}
    deps:
      - models/policies/${item.benchmark}/${item.backbone}-${item.policy}
      - goals/index/${evaluate.goal_source}-${goals.seed}.json
      - gift_core/data
      - gift_core/encoders.py
      - gift_core/evaluate.py
      - gift_core/goals.py
      - gift_core/injection.py
      - gift_core/policies
      - gift_core/sim
      - lerobot_policy_gift
      - tasks/evaluate.py
    params:
      - evaluate.trials_per_task
      - evaluate.seed_offset
      - benchmarks.${item.benchmark}.task_families
      - benchmarks.${item.benchmark}.settings   # not its budgets: the base is evaluated once
      - dataset.image_size
    outs:
      - metrics/evaluate/${item.backbone}-${item.policy}-${item.benchmark}-${evaluate.goal_source}-${goals.seed}.json: {cache: false}

  # the further training runs, evaluated as the main results (evaluate.goal_source's goals)
  evaluate_training_run:
    matrix:
      backbone: ${backbones}
      variant: ${finetune.variants}
      benchmark: ${evaluate.benchmarks}
      training_seed: ${extra_training_seeds}
    cmd: >-
      python -m tasks.cli run-stage evaluate --backbone ${item.backbone} --variant ${item.variant}
      --benchmark ${item.benchmark} --source ${evaluate.goal_source} --seed ${goals.seed}
      --training-seed ${item.training_seed}
    deps:
      - models/policies/${item.benchmark}/${item.backbone}-${item.variant}-seed${item.training_seed}
      - goals/index/${evaluate.goal_source}-${goals.seed}.json
      - gift_core/data
      - gift_core/encoders.py
      - gift_core/evaluate.py
      - gift_core/goals.py
      - gift_core/injection.py
      - gift_core/policies
      - gift_core/sim
      - lerobot_policy_gift
      - tasks/evaluate.py
    params:
      - evaluate.trials_per_task
      - evaluate.seed_offset
      - benchmarks.${item.benchmark}.task_families
      - benchmarks.${item.benchmark}.settings   # not its budgets: the base is evaluated once
      - dataset.image_size
    outs:
      - metrics/evaluate/${item.backbone}-${item.variant}-seed${item.training_seed}-${item.benchmark}-${evaluate.goal_source}-${goals.seed}.json: {cache: false}

  # GIFT with evaluate.extra_goal_sources' goals (the editor's `ours` beside GT main results) on the full matrix
  evaluate_editor:
    matrix:
      backbone: ${backbones}
      benchmark: ${evaluate.benchmarks}
      source: ${evaluate.extra_goal_sources}
    cmd: >-
      python -m tasks.cli run-stage evaluate --backbone ${item.backbone} --variant gift
      --benchmark ${item.benchmark} --source ${item.source} --seed ${goals.seed}
    deps:
      - models/policies/${item.benchmark}/${item.backbone}-gift
      - goals/index/${item.source}-${goals.seed}.json
      - gift_core/data
      - gift_core/encoders.py
      - gift_core/evaluate.py
      - gift_core/goals.py
      - gift_core/injection.py
      - gift_core/policies
      - gift_core/sim
      - lerobot_policy_gift
      - tasks/evaluate.py
    params:
      - evaluate.trials_per_task
      - evaluate.seed_offset
      - benchmarks.${item.benchmark}.task_families
      - benchmarks.${item.benchmark}.settings   # not its budgets: the base is evaluated once
      - dataset.image_size
    outs:
      - metrics/evaluate/${item.backbone}-gift-${item.benchmark}-${item.source}-${goals.seed}.json: {cache: false}

  # goal information: held-out action error of the GIFT policy with true / shuffled / no-information goals
  goal_info:
    matrix:
      backbone: ${backbones}
      benchmark: ${evaluate.benchmarks}
    cmd: python -m tasks.cli run-stage goal_info --backbone ${item.backbone} --benchmark ${item.benchmark}
    deps:
      - models/policies/${item.benchmark}/${item.backbone}-gift
      - data/datasets/${item.benchmark}
      - data/features/${item.benchmark}
      - data/split/${item.benchmark}
      - gift_core/data
      - gift_core/encoders.py
      - gift_core/features.py
      - gift_core/goal_info.py
      - gift_core/injection.py
      - gift_core/policies
      - gift_core/sim
      - gift_core/stats.py
      - gift_core/hardware.py
      - gift_core/train.py
      - lerobot_policy_gift
      - tasks/goal_info.py
    params:
      - seed
    outs:
      - metrics/goal_info/${item.benchmark}-${item.backbone}.json: {cache: false}

  # the same for the further training runs' GIFT policies (gift-seed1...): the training-runs tables' goal reading
  goal_info_training_run:
    matrix:
      backbone: ${backbones}
      benchmark: ${evaluate.benchmarks}
      training_seed: ${extra_training_seeds}
    cmd: >-
      python -m tasks.cli run-stage goal_info --backbone ${item.backbone} --benchmark ${item.benchmark}
      --training-seed ${item.training_seed}
    deps:
      - models/policies/${item.benchmark}/${item.backbone}-gift-seed${item.training_seed}
      - data/datasets/${item.benchmark}
      - data/features/${item.benchmark}
      - data/split/${item.benchmark}
      - gift_core/data
      - gift_core/encoders.py
      - gift_core/features.py
      - gift_core/goal_info.py
      - gift_core/injection.py
      - gift_core/policies
      - gift_core/sim
      - gift_core/stats.py
      - gift_core/hardware.py
      - gift_core/train.py
      - lerobot_policy_gift
      - tasks/goal_info.py
    params:
      - seed
    outs:
      - metrics/goal_info/${item.benchmark}-${item.backbone}-seed${item.training_seed}.json: {cache: false}

  # injection and modality ablations: the extra variants on one backbone, benchmark and setting
  evaluate_ablation:
    foreach: ${ablations.variants}
    do:
      cmd: >-
        python -m tasks.cli run-stage evaluate --backbone ${ablations.backbone} --variant ${item}
        --benchmark ${ablations.benchmark} --setting ${ablations.setting}
        --source ${evaluate.goal_source} --seed ${goals.seed}
      deps:
        - models/policies/${ablations.benchmark}/${ablations.backbone}-${item}
        - goals/index/${evaluate.goal_source}-${goals.seed}.json
        - gift_core/data
        - gift_core/encoders.py
        - gift_core/evaluate.py
        - gift_core/goals.py
        - gift_core/injection.py
        - gift_core/policies
        - gift_core/sim
        - lerobot_policy_gift
        - tasks/evaluate.py
      params:
        - evaluate.trials_per_task
        - evaluate.seed_offset
        - benchmarks.${ablations.benchmark}.task_families
        - dataset.image_size
      outs:
        - metrics/evaluate/${ablations.backbone}-${item}-${ablations.benchmark}-${evaluate.goal_source}-${goals.seed}.json: {cache: false}

  # goal sources where the ablations run: the GIFT policy there fed ablations.goal_sources' goals (degraded)
  evaluate_ablation_goal_source:
    foreach: ${ablations.goal_sources}
    do:
      cmd: >-
        python -m tasks.cli run-stage evaluate --backbone ${ablations.backbone} --variant gift
        --benchmark ${ablations.benchmark} --setting ${ablations.setting} --source ${item} --seed ${goals.seed}
      deps:
        - models/policies/${ablations.benchmark}/${ablations.backbone}-gift
        - goals/index/${item}-${goals.seed}.json
        - gift_core/data
        - gift_core/encoders.py
        - gift_core/evaluate.py
        - gift_core/goals.py
        - gift_core/injection.py
        - gift_core/policies
        - gift_core/sim
        - lerobot_policy_gift
        - tasks/evaluate.py
      params:
        - evaluate.trials_per_task
        - evaluate.seed_offset
        - benchmarks.${ablations.benchmark}.task_families
        - dataset.image_size
      outs:
        - metrics/evaluate/${ablations.backbone}-gift-${ablations.benchmark}-${item}-${goals.seed}.json: {cache: false}

  # goal-quality ablation: the GIFT policy fed goals from other sources (goal_quality: where the editor trains)
  evaluate_goal_source:
    foreach: ${goal_quality.sources}
    do:
      cmd: >-
        python -m tasks.cli run-stage evaluate --backbone ${goal_quality.backbone} --variant gift
        --benchmark ${goal_quality.benchmark} --setting ${goal_quality.setting} --source ${item} --seed ${goals.seed}
      deps:
        - models/policies/${goal_quality.benchmark}/${goal_quality.backbone}-gift
        - goals/index/${item}-${goals.seed}.json
        - gift_core/data
        - gift_core/encoders.py
        - gift_core/evaluate.py
        - gift_core/goals.py
        - gift_core/injection.py
        - gift_core/policies
        - gift_core/sim
        - lerobot_policy_gift
        - tasks/evaluate.py
      params:
        - evaluate.trials_per_task
        - evaluate.seed_offset
        - benchmarks.${goal_quality.benchmark}.task_families
        - dataset.image_size
      outs:
        - metrics/evaluate/${goal_quality.backbone}-gift-${goal_quality.benchmark}-${item}-${goals.seed}.json: {cache: false}

  # editing-seed robustness: the GIFT policy with goals generated at other seeds
  evaluate_seed:
    foreach: ${goals.extra_seeds}
    do:
      cmd: >-
        python -m tasks.cli run-stage evaluate --backbone ${goal_quality.backbone} --variant gift
        --benchmark ${goal_quality.benchmark} --setting ${goal_quality.setting}
        --source ${goals.seed_source} --seed ${item}
      deps:
        - models/policies/${goal_quality.benchmark}/${goal_quality.backbone}-gift
        - goals/index/${goals.seed_source}-${item}.json
        - gift_core/data
        - gift_core/encoders.py
        - gift_core/evaluate.py
        - gift_core/goals.py
        - gift_core/injection.py
        - gift_core/policies
        - gift_core/sim
        - lerobot_policy_gift
        - tasks/evaluate.py
      params:
        - evaluate.trials_per_task
        - evaluate.seed_offset
        - benchmarks.${goal_quality.benchmark}.task_families
        - dataset.image_size
      outs:
        - metrics/evaluate/${goal_quality.backbone}-gift-${goal_quality.benchmark}-${goals.seed_source}-${item}.json: {cache: false}

  report:
    cmd: python -m tasks.cli run-stage report
    deps:
      - metrics/evaluate
      - metrics/goals
      - metrics/pretrain   # the precision each base trained in, for the provenance
      - metrics/finetune
      - metrics/edit_quality
      - metrics/goal_info
      - gift_core/report.py
      - gift_core/stats.py
      - tasks/report.py
    params:
      - backbones
      - benchmarks
      - evaluate
      - ablations
      - goal_quality
      - goals
      - seed                    # the main run's, in the training-runs table
      - extra_training_seeds
    outs:
      - reports/tables:
          cache: false
    plots:
      - reports/figures:
          cache: false
    metrics:   # the headline numbers, committed to git so revisions and experiments compare
      - metrics/summary:
          cache: false

  # training losses as matplotlib images: DVC shows them as image plots (no JavaScript, works offline)
  loss_plots:
    cmd: python -m tasks.cli run-stage loss_plots
    deps:
      - metrics/pretrain
      - metrics/finetune
      - gift_core/loss_plots.py
      - tasks/loss_plots.py
    params:
      - backbones
      - evaluate.benchmarks
      - finetune.variants
      - ablations
    plots:
      - reports/plots:
          cache: false

  # base vs GIFT rollout videos (first videos.episodes_per_task seeds of every task), the goal under GIFT;
  # GIFT with each other goal source next to the main one on videos.goal_source_tasks
  videos:
    cmd: python -m tasks.cli run-stage videos
    deps:
      - models/policies/${goal_quality.benchmark}/${goal_quality.backbone}-base
      - models/policies/${goal_quality.benchmark}/${goal_quality.backbone}-gift
      - goals/index   # every source's index: the main results' and the compared sources'
      - gift_core/data
      - gift_core/encoders.py
      - gift_core/evaluate.py
      - gift_core/goals.py
      - gift_core/injection.py
      - gift_core/policies
      - gift_core/sim
      - gift_core/video.py
      - lerobot_policy_gift
      - tasks/videos.py
    params:
      - videos
      - goal_quality
      - evaluate.seed_offset
      - benchmarks.${goal_quality.benchmark}.task_families
      - dataset.image_size
    outs:
      - reports/videos:
          cache: false
