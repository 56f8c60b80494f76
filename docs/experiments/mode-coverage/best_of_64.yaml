# The cpu recipe plus best-of-many from the prior: 64 prior latents decoded per training view, the nearest
# pulled onto the true pose with the weight of the CVAE's own reconstruction term.
train:
  prior_best_of: 64
  prior_best_of_weight: 1.0
