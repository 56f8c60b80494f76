# The cpu recipe with twice the latent dimension: z in R^8 instead of R^4 (the encoder's mu and log sigma^2, the
# decoder's z embedding and the prior are 8-dimensional). Asks whether four dimensions are too few to share among
# the 4-6 look-alike places of a view without a landmark, so that the prior's mass reaches only some of them.
# Layout 0 (a tuning layout).
model:
  latent_dim: 8
