# Seventh recipe (issue 12): the sixth (humans_supervised.yaml) fine-tuned on damaged meshes as the
# matcher meets them. Diagnosis: with a 1 % hole filled, the shipped model's features move far
# from the hole (TOSCA_r horse14: 22 %, WKS 2 %) and its error rises by half (benchmarks/damaged.py:
# 2.28 -> 3.60 with a hole, 2.73 with 12 scan holes); it never saw a filled lid or a noisy surface.
# Changes against the sixth recipe:
# - data.damage: each side of a training pair is damaged with probability 0.5 by one hole
#   (0.3-3 % of the vertices), 4-20 scan holes (0.05-0.5 % each), vertex noise (0.05-0.3 edge
#   lengths) or noise and scan holes together, then prepared as match prepares it (holes filled),
#   the ground truth carried through (torch_fmaps.synthetic.augment);
# - data.val_damage: validation on the 8 clean pairs and on the same pairs with both sides damaged;
#   model_best.pt by the mean over all 16;
# - init_from the shipped model (the sixth run's model_best.pt), learning rate 2e-4.
data:
  n_verts: 4500
  n_verts_jitter: 0.33
  human_n_verts: [3000, 6000]
  kinds: [human, quadruped, human, freeform, human, quadruped]
  train_seeds: [0, 204]
  val_seeds: [100000, 100008]
  cache_dir: ~/.cache/torch_fmaps/synthetic
  damage:
    p: 0.5
    kinds: [hole, scan_holes, noise, scan]
  val_damage: true
model:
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
  fmap_supervision: 1.0
  soft_correspondence: 0.5
  tau_correspondence: 0.07
train:
  seed: 0
  lr: 0.0002
  init_from: torch_fmaps/models/default.pt
  lr_schedule: cosine
  warmup: 30
  lr_min_factor: 0.05
  steps: 800
  val_every: 100
  val_mode: match
  val_points: 500
  val_at_start: true
  checkpoint_every: 50
  clip: 1.0
