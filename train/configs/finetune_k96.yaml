# Third recipe (issue 6): fine-tune the second model (humanoid_mix.yaml -> runs/humanoid_mix/model.pt)
# with the functional-map layer at the inference basis size. Diagnosis of the second run: it beat WKS on
# animals but mapped human limbs onto their mirror twins; at the training layer's k = 30 even WKS
# flips most synthetic humanoids, so training never saw a layer that can tell left from right, while
# inference solves at k = 100 with the orientation term. Here the layer runs at k = 96 (= the
# network's k_diffusion, so the cached synthetic pairs and bases are reused), from the second model's
# weights, lower learning rate. Everything else as humanoid_mix.yaml.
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
  k: 96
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
  lr: 0.0003
  init_from: runs/humanoid_mix/model.pt
  lr_schedule: cosine
  warmup: 20
  lr_min_factor: 0.05
  steps: 800
  val_every: 400
  checkpoint_every: 50
  clip: 1.0
