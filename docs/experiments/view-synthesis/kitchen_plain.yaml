# The kitchen runs of view-synthesis, without synthesis: the cpu recipe's network and schedule at 146 px with a
# random 128 px crop, no critic (the kitchen has no ambiguity to resample), 3000 iterations.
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
