"""The commutativity layer inside your own training loop (the snippet to copy).

A tiny per-vertex MLP turns WKS into learned channels; ``CommutativeFMapLayer`` solves for the
functional maps in both directions, exactly and differentiably; an unsupervised loss (orthogonal,
bijective maps, no ground truth) trains the MLP through the solver. One procedural pair: a bumpy
sphere and a rotated, vertex-shuffled copy of it (so we can print the ground-truth error at the
end). Runs in a few seconds on a CPU:

    python examples/layer_in_training_loop.py
"""

import numpy as np
import torch
import trimesh

from torch_fmaps import CommutativeFMapLayer, EnergyConfig, SpectralBasis, TriangleMesh, wks
from torch_fmaps.losses import BijectivityLoss, OrthogonalityLoss

torch.manual_seed(0)
sphere = trimesh.creation.icosphere(3)
v = torch.tensor(sphere.vertices)
v = v * (1 + 0.2 * torch.sin(3 * v[:, :1] + 1) * torch.cos(2 * v[:, 1:2]) + 0.1 * v[:, 2:] ** 3 + 0.1 * v[:, 1:2])
mesh_x = TriangleMesh(v, torch.tensor(sphere.faces))
perm = torch.randperm(mesh_x.n_verts)  # vertex j of y is vertex perm[j] of x
rot = torch.tensor(trimesh.transformations.random_rotation_matrix(np.random.default_rng(0).random(3))[:3, :3])
mesh_y = TriangleMesh(mesh_x.verts[perm] @ rot.T, torch.argsort(perm)[mesh_x.faces])

# ---- the part people copy ------------------------------------------------------------------
basis_x, basis_y = SpectralBasis.from_mesh(mesh_x, 30), SpectralBasis.from_mesh(mesh_y, 30)
wks_x, wks_y = wks(basis_x, 32).float(), wks(basis_y, 32).float()
basis_x, basis_y = basis_x.to(dtype=torch.float32), basis_y.to(dtype=torch.float32)

net = torch.nn.Sequential(torch.nn.Linear(32, 64), torch.nn.ReLU(), torch.nn.Linear(64, 32))
layer = CommutativeFMapLayer(EnergyConfig(w_desc=0.1, w_lap=1e-3, w_comm=1.0), bidirectional=True)
orthogonality, bijectivity = OrthogonalityLoss(), BijectivityLoss()
optimiser = torch.optim.Adam(net.parameters(), lr=3e-4)

for step in range(31):
    C_xy, C_yx, info = layer(net(wks_x), net(wks_y), basis_x, basis_y)  # (30, 30) each
    loss = orthogonality(C_xy) + orthogonality(C_yx) + bijectivity(C_xy, C_yx)
    optimiser.zero_grad()
    loss.backward()  # implicit gradient through the solver
    optimiser.step()
    if step % 10 == 0:
        print(f"step {step:3d}  loss {loss.item():.2e}  solver {info['xy']['solver']}")
# ---------------------------------------------------------------------------------------------

C_gt = basis_y.pinv @ basis_x.evecs[perm]  # ground truth, only to show the result
err = (C_xy.detach() - C_gt).norm() / C_gt.norm()
print(f"relative error of C_xy against the ground-truth map: {err:.4f}")
