# Overlay on params.yaml: evaluate on one LIBERO suite (libero_goal, the registry's default) with few
# trials. Needs the optional extra: scripts/install_libero.sh VENV. LIBERO is evaluation-only: it has
# no scripted expert, so the dataset stays the embedded one and the goal sources that replay an expert
# (gt, degraded) and the ablations that use them are off. LIBERO offers only the visual_matching look.
profile: libero-smoke
goals:
  sources: [ours]
  extra_seeds: []
evaluate:
  benchmarks: [libero]
  settings: [visual_matching]
  trials_per_task: 1
  workers: 1
  goal_source: ours
ablations:
  variants: []
  goal_sources: []
