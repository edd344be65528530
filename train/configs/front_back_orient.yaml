# Fifth recipe (issue 6): front_back.yaml plus the orientation loss (torch_fmaps.losses.OrientationLoss,
# weight 5: 0 for a map that keeps the orientation, 2 per direction for a mirror image). The other
# losses score a map of a left-right symmetric body and its mirror image the same; this one does not.
data:
  n_verts: 4000
  n_verts_jitter: 0.25
  kinds: [humanoid, quadruped, humanoid, quadruped, freeform]
  train_seeds: [0, 400]    # creature seeds for training (procedural, never real data)
  val_seeds: [100000, 100016]
  cache_dir: ~/.cache/torch_fmaps/synthetic
model:                     # torch_fmaps.nn.model.ModelConfig (unchanged from default.yaml)
  n_wks: 64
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
  orientation: 5.0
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
