# Second recipe (issue 6): the first model (default.yaml) beat WKS on animals but swapped arms and
# legs on TOSCA_r humans. Changes, each from that diagnosis rather than from TOSCA_r scores:
# - humanoids with human proportions and pose range (torch_fmaps/synthetic/creatures.py, cache v2);
# - humanoids and quadrupeds drawn twice as often as free forms (the family cycle below);
# - meshes of 3000-5000 vertices (4000 +-25 %) instead of 2700-3300: real scans are ~5k;
# - cosine learning-rate decay (validation plateaued early at a constant rate);
# - a 16-pair validation set reported per family, and model_best.pt kept by validation error.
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
train:
  seed: 0
  lr: 0.001
  lr_schedule: cosine
  warmup: 50
  lr_min_factor: 0.05
  steps: 1400
  val_every: 200
  checkpoint_every: 50
  clip: 1.0
