# Eighth recipe (issue 11): the sixth (humans_supervised.yaml) fine-tuned on pairs of two people.
# Diagnosis: every human training pair so far showed one person twice (one phenotype, two poses),
# while real benchmarks pair different people (scans of ten subjects; mixed-source sets). On
# held-out Anny pairs whose two shapes have phenotypes moved by N(0, 0.3) each (8 pairs), the
# shipped model gives 2.05 against 1.05 for one person, and 4.86 at N(0, 1). Changes against the
# sixth recipe:
# - data.human_noise: each human shape's phenotype moves by N(0, 0.2) from the subject's
#   (PairConfig.human_noise), so a pair is two people of related build; the creatures are as before;
# - validation on pairs made the same way (model_best.pt by their mean error);
# - init_from the shipped model (the sixth run's model_best.pt), learning rate 2e-4.
data:
  n_verts: 4500
  n_verts_jitter: 0.33
  human_n_verts: [3000, 6000]
  human_noise: 0.2
  kinds: [human, quadruped, human, freeform, human, quadruped]
  train_seeds: [0, 204]      # 102 humans (two people each), 68 quadrupeds, 34 free forms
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
