"""A check of the plots the report, ``lsm bench`` and ``lsm compare`` write."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def assert_plot(path) -> None:
    """``path`` is a PNG file that decodes to an image of at least 100 x 100 pixels with more than
    one colour in it (a plot drawn, not an empty or blank canvas)."""
    from matplotlib.image import imread

    path = Path(path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{path}: not a PNG file"
    img = imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) >= 100, f"{path}: image of shape {img.shape}"
    assert np.ptp(img[..., :3]) > 0, f"{path}: a blank image"
