# Overlay on params.yaml: the testbed experiments of docs/testbed.md (one backbone, tabletop only, base policies
# scored on the validation seeds: scripts/testbed.sh). Not a pipeline profile.
profile: testbed
benchmarks:                     # replaces the default's
  tabletop:
    task_families: [pick, move_near, drawer, stack]
    demos: {episodes_per_task: 30}
    settings: [visual_matching, variant_aggregation]
    pretrain: {}
    finetune: {}
backbones: [mini-cogact]
evaluate:
  benchmarks: [tabletop]
  trials_per_task: 12
ablations:
  benchmark: tabletop
  goal_sources: []
