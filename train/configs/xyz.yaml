# The fourth recipe (front_back.yaml) with extrinsic input: vertex positions (centred, divided by
# sqrt(area)) instead of WKS, each training shape turned by a uniformly random rotation
# (model.augment_rotation: so3; x / y / z for data with a known up axis, none to switch it off).
# Not trained here: the shipped model is the WKS one.
data:
  n_verts: 4000
  n_verts_jitter: 0.25
  kinds: [humanoid, quadruped, humanoid, quadruped, freeform]
  train_seeds: [0, 400]
  val_seeds: [100000, 100016]
  cache_dir: ~/.cache/torch_fmaps/synthetic
model:
  inputs: xyz
  augment_rotation: so3
  k_diffusion: 96
  out_channels: 64
  width: 96
  n_blocks: 4
  dropout: 0.0
layer:
  k: 30
  w_desc: 0.1
  w_lap: 0.001
  w_comm: 1.0
  w_orient: 1.0
  solver: auto
loss:
  orthogonality: 1.0
  bijectivity: 1.0
  laplacian: 0.001
  coupling: 1.0
  tau: 0.07
train:
  seed: 0
  lr: 0.001
  lr_schedule: cosine
  warmup: 50
  lr_min_factor: 0.05
  steps: 2400
  val_every: 300
  checkpoint_every: 50
  clip: 1.0
