# Ninth recipe (issue 11): the eighth (humans_inter.yaml) with the feature-level loss only.
# Diagnosis: fine-tuning on pairs of two people with the functional-map supervision made held-out
# two-people pairs worse (1.92 -> 2.08 / 2.16). Between two people the true map is no isometry, and
# its functional map at the layer's k = 30 is not one the commutativity layer represents well, so
# that loss may pull the features towards maps the layer cannot make. The soft-correspondence
# loss asks the features themselves to agree at the true vertex, whatever the map's structure.
# Changes against the eighth recipe: fmap_supervision 0, soft_correspondence 1, human_noise 0.3
# (as the held-out two-people benchmark), 400 steps, 16 validation pairs (8 humans).
data:
  n_verts: 4500
  n_verts_jitter: 0.33
  human_n_verts: [3000, 6000]
  human_noise: 0.3
  kinds: [human, quadruped, human, freeform, human, quadruped]
  train_seeds: [0, 204]      # 102 humans (two people each), 68 quadrupeds, 34 free forms
  val_seeds: [100000, 100016]  # 8 humans (two people each), 5 quadrupeds, 3 free forms, never trained on
  cache_dir: ~/.cache/torch_fmaps/synthetic
model:                     # torch_fmaps.nn.model.ModelConfig (the shipped model's)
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
  fmap_supervision: 0.0
  soft_correspondence: 1.0
  tau_correspondence: 0.07
train:
  seed: 0
  lr: 0.0002
  init_from: torch_fmaps/models/default.pt
  lr_schedule: cosine
  warmup: 30
  lr_min_factor: 0.05
  steps: 400
  val_every: 100
  val_mode: match
  val_points: 500
  val_at_start: true
  checkpoint_every: 50
  clip: 1.0
