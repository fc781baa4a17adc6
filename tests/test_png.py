"""mbc_rl/png.py: the docs' figures as palette PNGs, same picture size, far fewer bytes."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from mbc_rl.png import write_palette_png  # noqa: E402


def test_a_figure_and_a_png_file_become_palette_pngs_of_the_same_size(tmp_path):
    fig, ax = plt.subplots(figsize=(6, 4))
    x = np.linspace(0, 10, 400)
    for k in range(4):
        ax.plot(x, np.sin(x + k), label=f"run {k}")
    ax.legend()
    rgb = tmp_path / "rgb.png"
    fig.savefig(rgb, dpi=80)
    write_palette_png(fig, tmp_path / "from_fig.png")
    plt.close(fig)
    write_palette_png(rgb, tmp_path / "from_file.png")
    for name in ("from_fig.png", "from_file.png"):
        with Image.open(tmp_path / name) as image, Image.open(rgb) as original:
            assert image.mode == "P" and image.size == original.size
            # the palette keeps the picture: mean colour error under 2 of 255 per channel
            error = np.abs(np.asarray(image.convert("RGB"), float) - np.asarray(original.convert("RGB"), float))
            assert error.mean() < 2.0
        assert (tmp_path / name).stat().st_size < rgb.stat().st_size
