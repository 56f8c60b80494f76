# The recipe that meets the ceiling targets on a 2-core CPU (archive: ceiling-v20). Deviations from the paper,
# each measured: a narrow one-block-per-stage ResNet at 128x128 with CoordConv channels and a flattened last
# feature map (pooling discards where a seam or a light sits); q(z | x, y) instead of q(z | y); a camera-frame
# translation head; an importance critic trained in a stage of its own after the CVAE, used at sampling time.
description: ceiling-grade CVAE for a CPU (resnet10 width 16 at 128x128, q(z|x,y), camera-frame head, importance critic)
hardware: 2 CPU cores
expected: 10 500 + 16 000 critic iterations, 23 min (Zen 5) to 35-77 min (Zen 3 EPYC); ceiling recall / coverage / precision 0.83-0.95 / 0.78-0.93 / 0.72-0.95 over the five layouts pre-registered to judge it (41, 53, 67, 88, 94; >= 0.9 on all three on 53 only); 0.91-0.99 / 0.91-0.96 / 0.87-0.93 on layouts 0 (the recipe's own), 17, 29
model:
  backbone: resnet10
  base_width: 16
  pooling: flatten
  coord_channels: true
  image_size: 128
  resize_size: 128
  encoder_input: pose+image
  translation_head: world+camera
  critic_depth: 3
train:
  iters: 10500
  schedule_reference_iters: 10500
  batch_size: 32
  latent_samples: 64
  lr: 0.001
  lr_schedule: cosine
  lr_min_ratio: 0.02
  lr_warmup_iters: 200
  beta: 0.65
  beta_warmup_start: 0
  beta_warmup_iters: 500
  ambiguous_fraction: 0.15
  backbone_precision: auto
  augment:
    random_crop: false
  critic_jitter_t: 0.04
  critic_jitter_deg: 6.0
  critic_iters: 16000
  critic_pool: 20000
  critic_lr: 0.001
  val_gamma: 0.05
  val_every: 3500
  val_size: 100
  val_samples: 500
  ckpt_every: 1000
sample:
  importance_factor: 8
