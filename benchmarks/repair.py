"""How long the repairs before the spectral solve take, hole filling above all, on meshes as they come.

    python benchmarks/repair.py                        # TOSCA_fullres openings, scan-like holes
    python benchmarks/repair.py --scan-holes 200       # a scan with more holes

Each row times :func:`torch_fmaps.prepare.prepare_mesh` (best of ``--repeats``, one thread) with
the default repairs and, as the baseline of the same run, with ``holes="keep"`` (every repair but
the fill); "fill" is the difference. Rows: the TOSCA_fullres meshes with openings as given
(david0's mouth and eyes: 3 holes), TOSCA_fullres david0 with ``--scan-holes`` small holes cut
(``synthetic.damage.remove_patches``, 0.03-0.08 % of the vertices each, patches that meet make one
hole), and TOSCA_r cat0 with the ``scan_holes`` damage. The last columns say what was filled.
"""

from __future__ import annotations

import argparse
import re
import sys
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _common import best_time, print_table  # noqa: E402

from torch_fmaps.holes import boundary_loops  # noqa: E402
from torch_fmaps.mesh import TriangleMesh  # noqa: E402
from torch_fmaps.prepare import prepare_mesh  # noqa: E402
from torch_fmaps.synthetic.damage import damage, remove_patches  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def meshes(scan_holes: int) -> list[tuple[str, TriangleMesh]]:
    """The benchmark's meshes, ``(label, mesh)``."""
    full = DATA / "TOSCA_fullres" / "off"
    rows = [(f"{name} (as given)", TriangleMesh.load(full / f"{name}.off", validate=False))
            for name in ("david0", "victoria0", "cat0")]
    david = rows[0][1]
    rows.append((f"david0 + {scan_holes} small holes", remove_patches(david, scan_holes, (0.0003, 0.0008), seed=0)))
    cat = TriangleMesh.load(DATA / "TOSCA_r" / "off" / "cat0.off")
    rows.append(("TOSCA_r cat0 + scan_holes", damage(cat, "scan_holes", seed=0)))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scan-holes", type=int, default=60, help="holes cut from TOSCA_fullres david0 (default 60)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per variant, best kept (default 3)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    rows = []
    for label, mesh in meshes(args.scan_holes):
        loops = len(boundary_loops(mesh.faces.numpy()))
        t_all, prepared = best_time(lambda: prepare_mesh(mesh), args.repeats)
        t_keep, _ = best_time(lambda: prepare_mesh(mesh, holes="keep"), args.repeats)
        filled = next((note for note in prepared.notes if note.startswith("filled")), "filled 0 holes")
        added = re.search(r"(\d+) vert\w* added", filled)
        rows.append([label, mesh.n_verts, loops, t_keep, t_all, t_all - t_keep, f"{t_all / t_keep:.2f}",
                     filled.split(" (")[0].removeprefix("filled "), int(added.group(1)) if added else 0])
        print(f"{label}: {t_all:.2f} s", flush=True)
    print_table(["mesh", "vertices", "boundary loops", "repairs but the fill (s)", "all repairs (s)", "fill (s)",
                 "ratio", "filled", "vertices added"], rows)


if __name__ == "__main__":
    main()
