"""Plan drawings as raster images: a sheet drawn in a paint or plan tool, or scanned, or
photographed, read as the lightness of its pixels on white paper (0 black, 255 white).

Every raster format that designers save a drawing in is read (PNG, JPEG, BMP, GIF, TIFF,
WebP): a scanned plan is mostly a JPEG or a TIFF. Three things the pixels alone do not say
are applied, as every image viewer applies them:
- a transparent sheet reads as white paper (drawing tools often save it transparent black);
- the EXIF orientation of a photographed sheet turns it upright;
- 16-bit and floating-point greys keep their own scale (Pillow's 8-bit conversion clips
  every 16-bit grey above 255 of 65535 to white, so a scan's dark grey lines vanished).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from archcomplete.errors import InputError, first_line

if TYPE_CHECKING:
    from PIL.Image import Image as PILImage

DRAWING_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".gif", ".tif", ".tiff", ".webp")
MAX_PIXELS = 16_000_000
_WIDE_GREYS = {"I": 65535.0, "I;16": 65535.0, "I;16L": 65535.0, "I;16B": 65535.0, "I;16N": 65535.0}


def is_drawing(spec: str | Path) -> bool:
    return Path(str(spec)).suffix.lower() in DRAWING_SUFFIXES


def read_drawing(path: str | Path) -> np.ndarray:
    """The drawing's lightness, float32 [rows, columns] from 0 (black) to 255 (white paper),
    rows running down the sheet as it is seen upright. Refused in one line: not an image,
    over 16 Mpx (checked from the header, before any pixel is decoded), or damaged."""
    from PIL import Image, ImageOps

    try:
        img = Image.open(path)
    except Image.DecompressionBombError as exc:
        raise InputError(path, f"over the 16 Mpx limit ({exc.__class__.__name__}: {str(exc).split('.')[0]})") from None
    except Exception as exc:
        raise InputError(path, f"not a readable image ({exc.__class__.__name__})") from None
    if img.width * img.height > MAX_PIXELS:
        raise InputError(path, f"{img.width} x {img.height} pixels is over the 16 Mpx limit")
    try:
        img.load()
        upright = ImageOps.exif_transpose(img)
    except Exception as exc:
        raise InputError(path, f"not a readable image ({exc.__class__.__name__}: {first_line(exc)})") from None
    return _lightness(upright)


def _lightness(img: PILImage) -> np.ndarray:
    if img.mode in _WIDE_GREYS or img.mode == "F":
        values = np.asarray(img, dtype=np.float64)
        if img.mode == "F":    # floating-point greys: 0..1 as most tools write them, else 0..255
            top = 1.0 if values.size and np.nanmax(values) <= 1.0 else 255.0
        else:
            top = _WIDE_GREYS[img.mode]
        light = np.clip(np.nan_to_num(values, nan=top) / top * 255.0, 0.0, 255.0)
        key = img.info.get("transparency")
        if isinstance(key, (int, float)):     # a PNG's transparent grey: paper
            light[values == key] = 255.0
        return light.astype(np.float32)
    return np.asarray(_on_white_paper(img).convert("L"), dtype=np.float32)


def _on_white_paper(img: PILImage) -> PILImage:
    """The drawing laid on white paper. Drawing and plan tools often save the background
    transparent, and mostly as transparent black: read as grey, the whole sheet was wall."""
    from PIL import Image

    if img.mode not in ("RGBA", "LA", "PA", "La", "RGBa") and "transparency" not in img.info:
        return img
    rgba = img.convert("RGBA")
    return Image.alpha_composite(Image.new("RGBA", rgba.size, (255, 255, 255, 255)), rgba)
