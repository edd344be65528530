# Sixth recipe (issue 11): fine-tune the shipped model (front_back.yaml's model_best.pt, which is
# torch_fmaps/models/default.pt) on synthetic humans of the Anny body model plus procedural
# quadrupeds and free forms, with the generator's ground truth in the loss. Diagnosis: the shipped
# model maps real human limbs onto their mirror twins (3-7x WKS's error on real scans); none of
# the unsupervised losses can tell a map of a left-right symmetric body from its mirror image,
# and procedural humanoids do not teach human anatomy. Changes:
# - data: half Anny humans (3000-6000 vertices, each shape remeshed on its own), a third
#   quadrupeds and a sixth free forms, so that animals do not regress; no procedural humanoids
#   (the model already saw them; whether they still help was not measured);
# - loss: fmap_supervision (the layer's maps against the ground truth's functional map, both
#   directions) and soft_correspondence (cross-entropy of the features' soft map at the true
#   vertex) on top of the unsupervised terms;
# - validation through the inference pipeline (val_mode: match: k = 100, orientation term,
#   ZoomOut) on 500 fixed vertices per pair, with the limb-swap rate of the humans; model_best.pt
#   by mean validation error, the initial model included (val_at_start);
# - fine-tuning: init_from the shipped model, learning rate 3e-4 with cosine decay.
data:
  n_verts: 4500
  n_verts_jitter: 0.33
  human_n_verts: [3000, 6000]
  kinds: [human, quadruped, human, freeform, human, quadruped]
  train_seeds: [0, 204]      # 102 humans, 68 quadrupeds, 34 free forms (synthetic only)
  val_seeds: [100000, 100008]  # 4 humans, 3 quadrupeds, 1 free form, never trained on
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
  fmap_supervision: 1.0
  soft_correspondence: 0.5
  tau_correspondence: 0.07
train:
  seed: 0
  lr: 0.0003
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
