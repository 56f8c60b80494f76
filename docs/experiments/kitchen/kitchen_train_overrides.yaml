model:
  resize_size: 146
train:
  val_every: 0
  ckpt_every: 1000
  augment:
    random_crop: true
