"""Text overlays on video frames (speed, action, signal, metrics so far)."""

from __future__ import annotations

from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

_FONT = None


def _font(size: int = 14):
    global _FONT
    if _FONT is None:
        try:
            _FONT = ImageFont.load_default(size=size)
        except TypeError:  # older Pillow
            _FONT = ImageFont.load_default()
    return _FONT


def draw_lines(frame: np.ndarray, lines: Sequence[str], origin=(8, 6), box_alpha: int = 150) -> np.ndarray:
    """Lines of text in a translucent box at the top left."""
    img = Image.fromarray(frame).convert("RGBA")
    over = Image.new("RGBA", img.size, (0, 0, 0, 0))
    d = ImageDraw.Draw(over)
    font = _font()
    widths = [d.textlength(t, font=font) for t in lines] or [0]
    h = 17 * len(lines) + 6
    d.rectangle([origin[0] - 4, origin[1] - 3, origin[0] + max(widths) + 6, origin[1] + h], fill=(0, 0, 0, box_alpha))
    for i, t in enumerate(lines):
        d.text((origin[0], origin[1] + 17 * i), t, fill=(255, 255, 255, 255), font=font)
    return np.asarray(Image.alpha_composite(img, over).convert("RGB"))
