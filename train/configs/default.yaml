# Default unsupervised run: the shipped model (torch_fmaps/models/default.pt) comes from this file.
data:
  n_verts: 3000            # synthetic meshes (each shape remeshed independently, +-10 %)
  train_seeds: [0, 400]    # creature seeds for training (procedural, never real data)
  val_seeds: [100000, 100008]
  cache_dir: ~/.cache/torch_fmaps/synthetic
model:                     # torch_fmaps.nn.model.ModelConfig
  n_wks: 64
  k_diffusion: 96
  out_channels: 64
  width: 96
  n_blocks: 4
  dropout: 0.0
layer:                     # CommutativeFMapLayer inside the training graph
  k: 30
  w_desc: 0.1
  w_lap: 0.001
  w_comm: 1.0
  w_orient: 1.0          # orientation-preserving operators: tell left from right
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
  steps: 2000
  val_every: 250
  checkpoint_every: 50
  clip: 1.0
