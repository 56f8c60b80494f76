model:
  base_width: 16
train:
  batch_size: 32
  lr: 0.001
  beta: 0.5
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
