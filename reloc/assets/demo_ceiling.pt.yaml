format: cvae-reloc-checkpoint
format_version: 1
method: cvae
model_config:
  backbone: resnet10
  base_width: 16
  pooling: flatten
  coord_channels: true
  feature_dim: 512
  latent_dim: 4
  embed_dim: 64
  hidden_dim: 128
  decoder_depth: 5
  encoder_depth: 5
  encoder_input: pose+image
  translation_head: world+camera
  critic_depth: 3
  image_size: 128
  resize_size: 128
train_config:
  iters: 10500
  batch_size: 32
  lr: 0.001
  lr_schedule: cosine
  lr_min_ratio: 0.02
  lr_warmup_iters: 200
  weight_decay: 0.001
  beta: 0.65
  beta_warmup_start: 0
  beta_warmup_iters: 500
  schedule_reference_iters: 10500
  lambda_r: 1.0
  lambda_t: 4.0
  latent_samples: 64
  ambiguous_fraction: 0.15
  critic_weight: 1.0
  critic_negatives: 64
  critic_jitter_t: 0.04
  critic_jitter_deg: 6.0
  critic_iters: 16000
  critic_lr: 0.001
  critic_pool: 20000
  augment:
    brightness: 0.3
    contrast: 0.3
    saturation: 0.3
    color_gain: 0.05
    blur_prob: 0.5
    blur_sigma_max: 1.5
    random_crop: false
  backbone_precision: auto
  val_every: 3500
  val_size: 100
  val_samples: 500
  val_gamma: 0.05
  ckpt_every: 1000
  log_every: 10
  seed: 0
sample_config:
  importance_factor: 8
normalization:
  center:
  - 2.4
  - 1.8
  - 1.5
  scale: 2.4
inference_precision: fp32
iteration: 26500
data:
- synthetic:ceiling
