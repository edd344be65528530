"""Draw the package's layout: one box per module, grouped by folder, arrows for imports across folders.

    python docs/layout.py                 # writes docs/img/layout.png
    python docs/layout.py --out FILE.png

Read from the source with ``ast`` (nothing is imported or run), so the picture is the tree as it
stands. Folders are columns; a module's lines of code are in its box; an arrow goes from a folder
to a folder it imports from, with the number of such imports (imports inside functions included).
"""

from __future__ import annotations

import argparse
import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "torch_fmaps"


def modules(package_dir: Path) -> dict[str, Path]:
    """``{dotted name: path}`` of every module of the package (``__main__`` left out)."""
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = path.relative_to(package_dir.parent).with_suffix("").parts
        if parts[-1] == "__main__":
            continue
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def imports(name: str, path: Path, known: set[str]) -> dict[str, bool]:
    """``{imported module: at top level}`` for the package's own modules that ``name`` imports."""
    tree = ast.parse(path.read_text())
    is_package = path.name == "__init__.py"
    base = name.split(".") if is_package else name.split(".")[:-1]
    top_level = {id(node) for node in tree.body}
    found: dict[str, bool] = {}

    def resolve(target: str) -> str | None:
        while target and target not in known:
            target = target.rpartition(".")[0]
        return target or None

    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = ".".join(base[: len(base) - node.level + 1])
                mod = f"{stem}.{node.module}" if node.module else stem
            else:
                mod = node.module or ""
            targets = [f"{mod}.{alias.name}" for alias in node.names] + [mod]
        for target in targets:
            hit = resolve(target)
            if hit and hit != name and hit.startswith(PACKAGE):
                found[hit] = found.get(hit, False) or id(node) in top_level
                break
    return found


def draw(out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mods = modules(ROOT / PACKAGE)
    known = set(mods)
    folders: dict[str, list[str]] = defaultdict(list)
    for name in mods:
        parts = name.split(".")
        folders[parts[1] if len(parts) > 2 or (len(parts) == 2 and mods[name].name == "__init__.py") else "(top level)"].append(name)
    order = ["(top level)"] + sorted(f for f in folders if f != "(top level)")
    place, width, height = {}, 2.6, 0.42
    for col, folder in enumerate(order):
        for row, name in enumerate(sorted(folders[folder])):
            place[name] = (col * (width + 0.9), -row * (height + 0.18))
    fig_h = max(len(v) for v in folders.values()) * 0.6 + 1.5
    fig, ax = plt.subplots(figsize=(len(order) * 3.6, fig_h))
    colours = plt.get_cmap("tab10")
    folder_of = {name: folder for folder, names in folders.items() for name in names}
    between: dict[tuple[str, str], int] = defaultdict(int)  # imports from one folder into another
    for name, path in mods.items():
        for target in imports(name, path, known):
            if folder_of[target] != folder_of[name]:
                between[folder_of[name], folder_of[target]] += 1
    top = height + 0.25
    for (a, b), count in between.items():
        xa = order.index(a) * (width + 0.9) + width / 2
        xb = order.index(b) * (width + 0.9) + width / 2
        bend = 0.25 if xa < xb else -0.45  # the two directions of a pair of folders on different arcs
        ax.annotate("", xy=(xb, top), xytext=(xa, top), arrowprops=dict(
            arrowstyle="->", lw=0.6 + 0.35 * count, alpha=0.45, color=colours(order.index(a) % 10),
            connectionstyle=f"arc3,rad={-bend}"))
        apex = top + abs(bend) * abs(xb - xa) / 2  # a quadratic arc rises rad * length / 2
        ax.text((xa + xb) / 2, apex + 0.05, str(count), fontsize=8, weight="bold",
                color=colours(order.index(a) % 10), ha="center", va="bottom")
    for col, folder in enumerate(order):
        x = col * (width + 0.9)
        ax.text(x, height + 0.02, folder if folder == "(top level)" else f"{folder}/", weight="bold", fontsize=10)
        for name in folders[folder]:
            px, py = place[name]
            lines = sum(1 for _ in mods[name].open())
            ax.add_patch(plt.Rectangle((px, py), width, height, fc=colours(col % 10), alpha=0.25, ec="0.2", lw=0.6))
            label = name.split(".")[-1] if mods[name].name != "__init__.py" else "__init__"
            ax.text(px + 0.08, py + height / 2, f"{label}  ({lines})", va="center", fontsize=8)
    ax.set_xlim(-0.3, len(order) * (width + 0.9))
    span = max(abs(order.index(b) - order.index(a)) for a, b in between) * (width + 0.9)
    ax.set_ylim(min(y for _, y in place.values()) - 0.5, top + 1.2 + 0.45 * span / 2)
    ax.axis("off")
    ax.set_title(f"{PACKAGE}: modules by folder (lines of code); arrows: imports from one folder into "
                 "another (their number; inside functions included)", fontsize=11)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(out)
    print(f"wrote {out}: {len(mods)} modules in {len(order)} folders")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "layout.png")
    draw(parser.parse_args().out)


if __name__ == "__main__":
    main()
