# The cpu recipe with twice the fusion width: image features and z each mapped to 128 (not 64) before they are
# added, so the decoder's first layer, the encoder's and the critic's image embeddings are wider too. Asks
# whether the decoder's miss of the no-landmark views' modes (section 3: 0.47 m even at a mode's own encoder
# mean) is a lack of capacity where z and the image meet. Layout 0 (a tuning layout).
model:
  embed_dim: 128
