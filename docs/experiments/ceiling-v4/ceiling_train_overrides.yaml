model:
  base_width: 16
train:
  batch_size: 32
  val_gamma: 0.05
  val_every: 4000
  val_size: 100
  val_samples: 500
  ckpt_every: 1000
  beta_warmup_start: 0
  beta_warmup_iters: 500
  schedule_reference_iters: 13000
