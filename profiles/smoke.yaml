# Overlay on params.yaml: the whole graph in a few minutes (the test suite's profile).
profile: smoke
benchmarks:                     # replaces the default's (tabletop only: Meta-World has tests of its own)
  tabletop: {task_families: [pick, drawer], demos: {episodes_per_task: 6}, settings: [visual_matching],
             pretrain: {}, finetune: {}}
pretrain: {epochs: 3, batch_size: 32}
finetune: {batch_size: 16, steps: null}   # one epoch: the suite stays fast
backbones: [mini-cogact]
editor:
  resolution: 32
  steps: 4
  turbo_steps: 2
  pretrain: {vae_steps: 20, transformer_steps: 20, batch_size: 4}
  lora: {epochs: 1, batch_size: 2, effective_batch: 2}
  susie: {train_steps: 20, batch_size: 4}
goals:
  sources: [gt, ours]
  extra_seeds: [22]
evaluate:
  benchmarks: [tabletop]
  trials_per_task: 2
  workers: 2                    # two mapped goal / rollout shards, as the default runs them
ablations:
  benchmark: tabletop
  backbone: mini-cogact
  variants: [film]
  goal_sources: []
goal_quality:
  backbone: mini-cogact
  sources: []                   # ours: evaluate.extra_goal_sources
videos:
  goal_source_tasks: [drawer]   # runs the per-source videos (GIFT with the editor's goals next to GT)
