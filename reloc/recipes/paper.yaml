# The paper's configuration as written (Zangeneh et al., IROS 2024, Sec. IV): every field at the code's default.
description: the paper's CVAE as written (ResNet-18 at 224x224, average pooling, M = 1000, AdamW lr 1e-4)
hardware: a CUDA GPU
expected: not measured on a GPU here; on a 2-core CPU it takes many hours
model: {}
train:
  iters: 30000
sample:
  importance_factor: 1
