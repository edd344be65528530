# Tenth recipe (issue 11): the ninth (humans_inter_soft.yaml) without the unsupervised terms.
# Diagnosis: in the ninth run the unsupervised losses outweighed the ground truth's ten to one
# (orthogonality + bijectivity 37 against soft correspondence 4 over the first 50 steps, and the
# soft term never fell: 3.96 -> 4.03); they cannot tell a body from its mirror image and assume
# an isometry that two people are not, and the limb swaps of the validation humans quadrupled.
# Changes against the ninth recipe: orthogonality, bijectivity, laplacian and coupling 0 (the
# soft-correspondence loss alone), learning rate 1e-4.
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
  orthogonality: 0.0
  bijectivity: 0.0
  laplacian: 0.0
  coupling: 0.0
  tau: 0.07
  fmap_supervision: 0.0
  soft_correspondence: 1.0
  tau_correspondence: 0.07
train:
  seed: 0
  lr: 0.0001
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
