# The kitchen rows of baselines-full (every method): the cpu recipe's network and schedule at 146 px with a random
# 128 px crop, no critic, 3000 iterations; the same settings as view-synthesis's runs without synthesis.
model:
  resize_size: 146
  critic_depth: 0
train:
  iters: 3000
  critic_iters: 0
  ambiguous_fraction: 0.0
  val_every: 0
  ckpt_every: 1000
  augment:
    random_crop: true
sample:
  importance_factor: 1
