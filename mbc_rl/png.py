"""The figures the docs carry, as 256-colour palette PNGs: a third of the RGB file's size for flat-colour plots and
renders, and the tree stays under its 12 MB (DEVELOPERS.md)."""

from __future__ import annotations

import io
from pathlib import Path


def write_palette_png(source, dest: Path) -> None:
    """Write `source` (a PNG's path, or a matplotlib figure) to `dest` with a 256-colour palette."""
    from PIL import Image

    if hasattr(source, "savefig"):  # a matplotlib figure: render it once, in memory
        buffer = io.BytesIO()
        source.savefig(buffer, format="png", dpi=80)
        buffer.seek(0)
        source = buffer
    with Image.open(source) as image:
        palette = image.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    palette.save(dest, format="PNG", optimize=True)
