# v19 with 16 000 critic-stage steps instead of 8000 (archive: ceiling-v20; chosen on the seed-2000 views of v16:
# 0.952 / 0.926 / 0.933 against 0.953 / 0.924 / 0.920). v19: v16 with a critic stage: after the CVAE's 10 500 iterations, 8000 steps train the importance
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
  critic_iters: 16000
  critic_pool: 20000
  critic_lr: 0.001
