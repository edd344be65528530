# Eleventh recipe (issue 11): the tenth (humans_inter_gt.yaml) on pairs of one person and of two
# people together. Diagnosis: the tenth run, on pairs of two people alone, improved the typical
# held-out pair (validation humans 2.49 -> 2.01) but lost the worst pair (9.85 -> 15.1) and
# TOSCA_r's david (1.33 -> 1.80): a model tuned to related builds forgets what the shipped one
# knows. Changes against the tenth recipe:
# - data.also: 102 more pairs of one person (human_noise 0, kinds human, fresh seeds) and 102 of
#   two unrelated people (human_noise 1: children against adults, as mixed-source sets pair them)
#   beside the 204 of the tenth run, with 8 validation pairs of each (human_one, human_far);
# - 1500 steps, validation every 250.
# init_from is the model shipped when the run was made (the sixth run's, commit 068cf14); since
# this run's model was shipped, reproduce it with --set train.init_from=<068cf14's default.pt>.
data:
  n_verts: 4500
  n_verts_jitter: 0.33
  human_n_verts: [3000, 6000]
  human_noise: 0.3
  kinds: [human, quadruped, human, freeform, human, quadruped]
  train_seeds: [0, 204]      # 102 humans (two people each), 68 quadrupeds, 34 free forms
  val_seeds: [100000, 100016]  # 8 humans (two people each), 5 quadrupeds, 3 free forms, never trained on
  cache_dir: ~/.cache/torch_fmaps/synthetic
  also:
    - human_noise: 0.0
      kinds: [human]
      train_seeds: [300000, 300102]   # 102 pairs of one person, never in another set
      val_seeds: [100100, 100108]     # 8 such pairs, never trained on
      label: one
    - human_noise: 1.0
      kinds: [human]
      train_seeds: [310000, 310102]   # 102 pairs of two unrelated people (children and adults mixed)
      val_seeds: [100200, 100208]     # 8 such pairs, never trained on
      label: far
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
  steps: 1500
  val_every: 250
  val_mode: match
  val_points: 500
  val_at_start: true
  checkpoint_every: 50
  clip: 1.0
