# Overlay on params.yaml: evaluate on one LIBERO suite (libero_goal, the registry's default) with few
# trials. Needs the optional extra: scripts/install_libero.sh VENV. LIBERO is evaluation-only (no
# expert), so the dataset stays the embedded one; LIBERO offers only the visual_matching look.
profile: libero-smoke
evaluate:
  benchmarks: [libero]
  settings: [visual_matching]
  trials_per_task: 1
  workers: 1
