# A few-second run for tests and smoke checks.
data:
  n_verts: 800
  train_seeds: [0, 3]
  val_seeds: [1000, 1001]
  cache_dir: ~/.cache/torch_fmaps/synthetic
model:
  n_wks: 16
  k_diffusion: 24
  out_channels: 12
  width: 16
  n_blocks: 1
  dropout: 0.0
layer:
  k: 12
  w_desc: 0.1
  w_lap: 0.001
  w_comm: 1.0
  w_orient: 0.0            # a missing weight is MATCHING_ENERGY's (w_orient 1); off here for speed
  solver: dense
loss:
  orthogonality: 1.0
  bijectivity: 1.0
  laplacian: 0.001
  coupling: 1.0
  tau: 0.07
train:
  seed: 0
  lr: 0.001
  steps: 6
  val_every: 3
  checkpoint_every: 2
  clip: 1.0
