# Overlay on params.yaml: LIBERO's libero_goal suite (the registry's default) in the matrix, few trials.
# Needs the optional extra: scripts/install_libero.sh VENV. LIBERO ships no scripted expert and its
# demonstrations are a hub dataset, so here make_dataset@libero stops with that reason; with the
# LIBERO demos converted to LeRobot format under data/datasets/libero the rest of the graph runs.
# LIBERO offers only the visual_matching look.
profile: libero-smoke
benchmarks:                     # replaces the default's
  libero:
    task_families: [open_the_middle_drawer_of_the_cabinet]
    demos: {episodes_per_task: 2}
    settings: [visual_matching]
    pretrain: {}
    finetune: {}
goals:
  sources: [ours]
  extra_seeds: []
evaluate:
  benchmarks: [libero]
  trials_per_task: 1
  workers: 1
  goal_source: ours
  extra_goal_sources: []
ablations:
  benchmark: libero
  variants: []
  goal_sources: []
goal_quality:
  benchmark: libero
  sources: []
videos:
  goal_source_tasks: []          # the default names tabletop tasks
