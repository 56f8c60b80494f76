# v16 with a critic stage (archive: ceiling-v20): after the CVAE's 10 500 iterations, 8000 steps train the importance
# critic alone against the frozen CVAE on a pool of 20 000 views whose features are computed once
# (train.critic_iters, critic_pool), with its jitter widened from 3 cm / 3 deg to 10 cm / 6 deg (0.04 normalised
# units at the ceiling's 2.4 m scale), chosen on the seed-2000 views. The CVAE trains exactly as in v16.
model:
  encoder_input: pose+image
  translation_head: world+camera
  critic_depth: 3
  base_width: 16
train:
  batch_size: 32
  lr: 0.001
  beta: 0.65
  ambiguous_fraction: 0.15
  lr_schedule: cosine
  lr_min_ratio: 0.02
  lr_warmup_iters: 200
  val_gamma: 0.05
  val_every: 3500
  val_size: 100
  val_samples: 500
  ckpt_every: 1000
  beta_warmup_start: 0
  beta_warmup_iters: 500
  schedule_reference_iters: 10500
  critic_jitter_t: 0.04
  critic_jitter_deg: 6.0
  critic_iters: 8000
  critic_pool: 20000
  critic_lr: 0.001
