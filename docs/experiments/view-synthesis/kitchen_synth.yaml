# The kitchen runs of view-synthesis, with depth synthesis (the paper's sigma 10 cm / 10 deg, half the training images): the cpu recipe's network and schedule at 146 px with a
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
  synthesis:
    mode: depth
    fraction: 0.5
    sigma_t_m: 0.10
    sigma_deg: 10.0
sample:
  importance_factor: 1
