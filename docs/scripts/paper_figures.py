"""Copy the paper's figures of a reproduction into docs/figures, small.

`encircle reproduce` writes each of the paper's Figs. 4 and 6-11 as
``fig04-graphs.png`` ... ``fig11-experiment-filter.png`` (150 dpi, full
colour). The copies the README shows are the same images reduced to a
256-colour palette, which keeps lines and text intact at a third of the size.

Run:
    encircle reproduce --out runs/paper
    python docs/scripts/paper_figures.py runs/paper docs/figures
"""

from __future__ import annotations

import sys
from pathlib import Path

from PIL import Image

from encircle.report import PAPER_FIGURES


def main(source: Path, target: Path) -> None:
    target.mkdir(parents=True, exist_ok=True)
    for figure, name in PAPER_FIGURES.items():
        with Image.open(source / name) as image:
            small = image.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
            small.save(target / name, optimize=True)
        print(f"{figure}: {target / name} ({(target / name).stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit("usage: python docs/scripts/paper_figures.py REPRODUCE_DIR FIGURES_DIR")
    main(Path(sys.argv[1]), Path(sys.argv[2]))
