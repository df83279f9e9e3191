# Overlay on params.yaml: the paper's scale (appendix A). Validated by the tests, not run on this machine.
profile: paper
dataset:
  image_size: 224
benchmarks:
  tabletop:
    task_families: [pick, move_near, drawer, put_in_drawer, stack, put_on, put_in_basket]
    demos: {episodes_per_task: 1000}
    settings: [visual_matching, variant_aggregation]
    pretrain: {}
    finetune: {}
pretrain: {epochs: 1, batch_size: 256, lr: 1.0e-5}     # public checkpoints stand here at paper scale
finetune:   # one epoch, as the paper
  epochs: 1
  steps: null
  batch_size: 256
  lr: 1.0e-5
  # pi0.5 "LoRA-enabled 300M action expert" (appendix): LoRA on every attention and MLP projection of the action
  # expert, whose own weights stay frozen (openpi's gemma_300m_lora: rank 32, alpha 32); Proj_g, ZeroConv and
  # the expert's in/out projections train as well
  lora:
    pi05: {rank: 32, alpha: 32, home: action_expert,
           targets: [q_proj, k_proj, v_proj, o_proj, gate_proj, up_proj, down_proj]}
editor:
  base: black-forest-labs/FLUX.1-Fill-dev
  resolution: 512
  steps: 20
  turbo_steps: 4
  alpha: 0.5
  inject_frac: 0.25
  dtype: bfloat16
  gradient_checkpointing: true
  cpu_offload: true
  lora: {rank: 32, alpha: 32, init: gaussian, epochs: 3, batch_size: 6, effective_batch: 144, lr: 1.0e-4,
         text_dropout: 0.1, image_dropout: 0.1}
evaluate:
  benchmarks: [tabletop]
  goal_source: ours
  extra_goal_sources: []
  trials_per_task: 24
  workers: 8
ablations:
  benchmark: tabletop            # the paper's ablations run on SIMPLER
  goal_sources: []               # the goal sources: goal_quality, on the same benchmark
goal_quality:
  sources: [degraded, susie, turbo, gt]
# Real VLAs (lerobot classes, hub weights; a GPU machine): SmolVLA, and pi0.5 as the paper's real-robot policy
# (LoRA + GIFT on the third-person camera: finetune.lora above; lerobot_policy_gift gift_pi05).
backbones: [mini-openvla, mini-cogact, mini-pi0, smolvla, pi05]
backbone_init: {smolvla: lerobot/smolvla_base, pi05: lerobot/pi05_base}
