# Twelfth recipe (issue 11): the eleventh (humans_mixed_gt.yaml) continued from its model on
# twice the people. Why: the eleventh run's validation was still falling at its last step (1.94 at
# 750 -> 1.88 at 1500) on 408 pairs seen 3.7 times each, and real scans are matched at the vertex
# counts of inference (3k-10k after simplification; the seventh run's lesson), not 3k-6k alone.
# Changes against the eleventh recipe:
# - data.also: 306 more pairs on fresh seeds, 3000-10000 vertices: 102 of one person, 102 of two
#   related people, 102 of two unrelated people (no validation pairs of their own: the 32 of the
#   eleventh run validate, so the two runs' tables compare);
# - from the eleventh run's model (the shipped one), learning rate 5e-5, 2000 steps.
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
    - human_noise: 0.0
      kinds: [human]
      human_n_verts: [3000, 10000]
      train_seeds: [320000, 320102]   # 102 more pairs of one person, 3k-10k vertices
      val_seeds: [0, 0]
      label: one
    - human_noise: 0.3
      kinds: [human]
      human_n_verts: [3000, 10000]
      train_seeds: [330000, 330102]   # 102 more pairs of two related people
      val_seeds: [0, 0]
    - human_noise: 1.0
      kinds: [human]
      human_n_verts: [3000, 10000]
      train_seeds: [340000, 340102]   # 102 more pairs of two unrelated people
      val_seeds: [0, 0]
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
  lr: 0.00005
  init_from: torch_fmaps/models/default.pt
  lr_schedule: cosine
  warmup: 30
  lr_min_factor: 0.05
  steps: 2000
  val_every: 250
  val_mode: match
  val_points: 500
  val_at_start: true
  checkpoint_every: 50
  clip: 1.0
