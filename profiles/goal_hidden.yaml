# Overlay on params.yaml: the positive control of goal reading as a pipeline run (issue #21).
# Meta-World reach-v3 and push-v3 with each task's goal site transparent (`metaworld_goal_hidden`): the first
# frame does not show the target, the GT goal frame does, and the scripted experts, physics and success are
# Meta-World's. It is the paper's regime: a base that can do the motion, a failure that comes from not knowing
# the goal, a goal image that carries it. Run: `make pipeline PROFILE=goal_hidden`, which merges this file into
# params.yaml first, as DVC reads params.yaml (in its own clone: it shares the default matrix's output paths).
# The default matrix holds the same benchmark, recipe and ablation rows beside the others; this profile runs it
# alone, with the goal-quality rows (gt, degraded) on it too. Recipe as docs/goal-reading.md's ladder
# (200 demos per task, 12 held out, a 10-epoch base). The fine-tune budget, shared by GIFT, its no-goal twin
# and the ablations, was chosen on the validation seeds (README, "Goal reading in the pipeline").
profile: goal_hidden
benchmarks:                      # replaces the default's
  metaworld_goal_hidden:
    task_families: [reach-v3, push-v3]
    demos:
      episodes_per_task: 200
      held_out_per_task: 12      # the goal-information set: 12 per task, shuffled within the task
    settings: [visual_matching]
    pretrain: {epochs: 10}       # the ladder's base; 30 epochs made GIFT read its goal less (docs/goal-reading.md)
    finetune: {steps: 1500}      # validation, GIFT minus its twin, smallest over the backbones: +5.2 (500 steps: +1.0)
editor:                          # trained but unused: an instruction-only editor cannot know a target that only
  pretrain: {vae_steps: 20, transformer_steps: 20}   # the goal image shows, so the goal sources are gt and degraded
  excluded_benchmarks: []        # the one benchmark here; the default leaves it out of the editor's triples
  lora: {epochs: 1}
  susie: {train_steps: 20}
goals:
  sources: [gt, degraded]
  extra_seeds: []                # editing-seed robustness needs an editor source
evaluate:
  benchmarks: [metaworld_goal_hidden]
  extra_goal_sources: []
ablations:
  benchmark: metaworld_goal_hidden
  goal_sources: []               # degraded: goal_quality.sources, on the same benchmark
goal_quality:
  benchmark: metaworld_goal_hidden
  sources: [degraded]
videos:
  goal_source_tasks: [reach-v3, push-v3]
