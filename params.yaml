# gift: every knob of the experiment matrix. Validated on load by gift_core/config.py:
# a misspelled key or an impossible value fails at once, naming the key.
# This file is the embedded default (CPU, offline, real pretrained encoders, tiny editor).
# Overlays: profiles/smoke.yaml (the test suite), profiles/paper.yaml (paper scale, not run here).
profile: embedded
seed: 0
# More training runs of GIFT and its no-goal twin, e.g. [1]: each fine-tunes both again from the same base at
# that seed and evaluates them on the test seeds; the report's training_runs tables pool them with run 0. One
# run's GIFT - twin swung by up to 20 points between fine-tune seeds on Meta-World (README, "A second training
# run"). None by default: a run costs every fine-tune and main-table evaluation of gift and baseline again.
extra_training_seeds: []

# Every benchmark of the matrix: its own demos, split, features and policies. The editor trains on
# the triples of all of them (a mixed set, as in the paper's appendix A.2).
benchmarks:
  tabletop:                  # 4 of the 7 families, as SIMPLER's 4 tasks per robot (all 7: profiles/paper.yaml)
    task_families: [pick, move_near, drawer, stack]
    demos:                   # how the demos are recorded (stage make_dataset; the budgets below are not its params)
      episodes_per_task: 30
      held_out_per_task: 10  # recorded on top and held out: the goal-information set (within-task shuffles)
      settings: {visual_matching: 0.5, variant_aggregation: 0.5}   # varied looks, as real datasets (docs/testbed.md)
    settings: [visual_matching, variant_aggregation]   # evaluated in both (SIMPLER's VM and VA)
    pretrain: {}             # the pretrain and finetune sections' recipes ({}: none of this benchmark's own)
    finetune: {}
  metaworld:
    task_families: [reach-v3, button-press-topdown-v3, drawer-open-v3, push-v3]
    demos: {episodes_per_task: 100, held_out_per_task: 10}   # 100: chosen on the validation seeds with the two
    settings: [visual_matching]   # lines below (README, "Visible-target Meta-World: the recipe"): GIFT minus its
                                  # twin on reach-v3 + push-v3, smallest over the backbones, +7.3 (12 demos, 30
                                  # epochs, 500 steps: -1.0). VM only (time)
    pretrain: {epochs: 5}    # about the pretrain steps of 12 demos x 30 epochs (2100 against 1530)
    finetune: {steps: 3000}  # session 24, float32 (AVX2): smallest +4.2, against +3.1 or less at 1500 (500: +0.0)
  metaworld_goal_hidden:     # the positive control of goal reading: each task's goal site transparent, so the
    task_families: [reach-v3, push-v3]   # first frame does not show the target and the GT goal frame does
    demos: {episodes_per_task: 200, held_out_per_task: 12}   # the recipe of docs/goal-reading.md's ladder and
                                                             # profiles/goal_hidden.yaml
    settings: [visual_matching]
    pretrain: {epochs: 10}   # 30 epochs made GIFT read its goal less (docs/goal-reading.md)
    finetune: {steps: 1500}  # chosen on the validation seeds (README, "Goal reading in the pipeline"): +5.2
                             # smallest GIFT-minus-twin gain over the backbones, against +1.0 at 500 steps

dataset:                     # shared by every benchmark's demonstrations
  setting: visual_matching   # demos are recorded in the canonical look
  image_size: 128
  wrist_camera: false
  seed: 0
  train_fraction: 0.9

backbones: [mini-openvla, mini-cogact, mini-pi0]
# backbones: [mini-openvla, mini-cogact, mini-pi0, smolvla]   # + lerobot's SmolVLA, tiny, from scratch (cost: README, SmolVLA)
# starting weights of a backbone: scratch (default), a hub id or a local folder (lerobot backbones: smolvla)
backbone_init: {}

pretrain:
  epochs: 30
  batch_size: 64
  lr: 3.0e-4
  checkpoint_every: 500
  precision: auto            # bfloat16 autocast where the CPU has native bf16 (AVX512-BF16 / AMX: 1.55x steps/s
                             # for mini-cogact), else float32 (AVX2: bf16 ran 0.10x); `gift info` shows the choice

finetune:
  epochs: 1                  # replaced by steps when steps is set
  # Budget in optimiser steps, on one principle: the same per-parameter Adam travel (lr x steps) as the
  # paper's single epoch. Adam moves a parameter by about lr per step, so lr x steps bounds how far the
  # zero-initialised injection can grow: the paper's epoch of Fractal (3.8M frames at batch 256, ~14.8k
  # steps) at lr 1e-5 gives 0.15; here 500 steps at lr 3e-4 (1500 at 1e-4 until #14: the same travel, a
  # third of the steps). One tabletop epoch is only ~100 steps.
  # GIFT and the no-goal baseline share this section, so they get the same budget.
  steps: 500
  batch_size: 32
  lr: 3.0e-4
  checkpoint_every: 100
  precision: float32         # not auto: bfloat16 measured 0.87-1.07x even with native bf16, 0.08x on AVX2
  variants: [gift, baseline]

variants:
  gift:        {goal: true,  semantic_contrast: true,  injection: zeroconv,   use_language: true}
  baseline:    {goal: false, semantic_contrast: true,  injection: zeroconv,   use_language: true}
  no_contrast: {goal: true,  semantic_contrast: false, injection: zeroconv,   use_language: true}
  film:        {goal: true,  semantic_contrast: true,  injection: film,       use_language: true}
  cross_attn:  {goal: true,  semantic_contrast: true,  injection: cross_attn, use_language: true}
  no_language: {goal: true,  semantic_contrast: true,  injection: zeroconv,   use_language: false}

editor:
  base: embedded             # or black-forest-labs/FLUX.1-Fill-dev, or a local folder holding it
  resolution: 64             # side of each diptych panel (the diptych is resolution x 2*resolution)
  steps: 20
  turbo_steps: 4
  alpha: 0.5
  inject_frac: 0.25
  guidance_scale: 30.0
  dtype: float32
  gradient_checkpointing: false
  cpu_offload: false
  pretrain:
    vae_steps: 3000            # bench/vae_recipe.py: GT goals through it keep 62% of the objects (1000 steps: 7%)
    transformer_steps: 600
    batch_size: 16
    lr: 1.0e-3
  lora:
    rank: 32
    alpha: 32
    init: gaussian
    epochs: 3
    batch_size: 6              # per device
    effective_batch: 36        # per optimizer step: 6 accumulation steps on one device
    lr: 1.0e-4
    text_dropout: 0.1
    image_dropout: 0.1
  excluded_benchmarks: [metaworld_goal_hidden]   # not trained on: its instructions do not name the target
  susie:                     # IP2P-style editor trained on the same triples (the "susie" goal source)
    train_steps: 400
    batch_size: 16
    lr: 1.0e-3
    text_dropout: 0.05       # InstructPix2Pix's conditioning dropout
    image_dropout: 0.05
    guidance_scale: 7.5
    image_guidance_scale: 1.5

goals:
  seed: 42
  sources: [gt, ours, ours_filtered, turbo, susie, degraded]   # each generated at goals.seed
  seed_source: ours                              # the editor whose seed robustness is measured
  extra_seeds: [22, 62]                          # seed_source again at these seeds
  degraded: blur_noise                           # blur_noise | other_task
  filter:                                        # ours_filtered: best of K candidates by the goal scorer
    candidates: 4                                # K (ours' generation cost times K, plus scoring)
    hidden: 64                                   # the scorer MLP (trained on the training triples only)
    steps: 300
    lr: 1.0e-3

evaluate:
  benchmarks: [tabletop, metaworld, metaworld_goal_hidden]   # each in its own settings (benchmarks.<name>.settings)
  trials_per_task: 48         # 4x the 12 of f23bc03 (issue #14); see the README on what it costs
  seed_offset: 100000
  validation_seed_offset: 200000    # recipes are chosen on these seeds (run-stage evaluate --seeds validation)
  workers: 2                  # rollout / goal shards: one per core
  envs_per_worker: 32         # episodes each worker steps in lockstep (speed only, not a DVC param); 32: 1.64x env-steps/s of 8
  policies: [base, gift, baseline]   # main results per backbone; base = the pretrained policy
  # Goals for the main results (at goals.seed). The embedded editor is a tiny stand-in, so the main table
  # isolates the injector with GT goals; the goal-quality table shows the editor's goals (profiles/paper: ours).
  goal_source: gt
  extra_goal_sources: [ours]         # GIFT with the editor's goals too, on every backbone/benchmark/setting

# Ablations run on one backbone and setting, as in the paper; base / gift / ours come from the main results.
# The injection and modality ablations run where GIFT reads its goal (the positive control: on the tabletop
# the goal carries nothing the first frame lacks, README "Goal reading"); the goal sources are compared where
# the editor trains. The ablation variants share the benchmark's fine-tune budget (benchmarks.<b>.finetune).
ablations:
  benchmark: metaworld_goal_hidden
  backbone: mini-cogact
  setting: visual_matching
  variants: [no_contrast, film, cross_attn, no_language]   # extra fine-tunes (injection and modality tables)
  goal_sources: [degraded]   # GIFT there with these goals too: beside gt, the goal-source rows where only the
                             # goal image names the target (an instruction-only editor cannot know it)

goal_quality:                # goal-quality, edit-quality and editing-seed tables; the videos
  benchmark: tabletop
  backbone: mini-cogact
  setting: visual_matching
  sources: [degraded, susie, turbo, ours_filtered]   # the gift policy with other goals (ours comes from
                                                     # evaluate.extra_goal_sources)

videos:                      # stage videos: base vs GIFT on the goal-quality backbone and benchmark
  episodes_per_task: 1       # the first K evaluation seeds of every task (at most evaluate.trials_per_task)
  fps: 10
  # goal-dependent tasks (the goal shows which object): also GIFT with each other evaluated goal source
  # (evaluate.extra_goal_sources, goal_quality.sources) next to GIFT with evaluate.goal_source's goals
  goal_source_tasks: [move_near, stack]

tracking:
  uri: sqlite:///mlflow/mlflow.db
  experiment: gift

orchestration:
  task_runner: thread        # thread | dask | ray
  retries: 1
