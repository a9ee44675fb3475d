"""Image files at the boundary: read with ``cv2.imdecode(..., IMREAD_UNCHANGED)`` (8- or 16-bit grey,
BGR or BGRA, converted to RGB, alpha ignored). Before decoding, the file (a regular file of at most
:data:`MAX_IMAGE_BYTES`) has its header read (``PIL.Image.open`` reads only the header) and is refused
when it declares more than :data:`MAX_IMAGE_PIXELS` pixels: measuring costs about 165 bytes per pixel,
so the budget keeps one image under about 2 GB.
"""
from __future__ import annotations

import io
import pathlib
import re
import warnings

import cv2
import numpy as np

from .. import fileio

__all__ = ["read_image", "IMAGE_SUFFIXES", "MAX_IMAGE_PIXELS", "MAX_IMAGE_BYTES"]

#: Pixel budget of an image (file, video frame, calibration size): 12 Mpx (e.g. 4000 x 3000).
#: ``measure`` needs about 165 bytes per pixel (ray table and working images), so about 2 GB.
MAX_IMAGE_PIXELS = fileio.MAX_IMAGE_PIXELS
#: Largest image file read, bytes (12 Mpx of 16-bit RGB uncompressed is 72 MB).
MAX_IMAGE_BYTES = 128 * 1024 * 1024

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".pnm", ".webp")


class _Fail(Exception):
    """A user error: its message is printed and the command exits with 2."""


def _to_rgb(img, src):
    if img is None:
        raise _Fail(f"{src}: cannot read the image (missing, unreadable or not an image)")
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        raise _Fail(f"{src}: unsupported pixel type {img.dtype}")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        elif img.shape[2] == 1:
            img = img[..., 0]
        else:
            raise _Fail(f"{src}: unsupported number of channels {img.shape[2]}")
    elif img.ndim != 2:
        raise _Fail(f"{src}: unsupported image shape {img.shape}")
    return img


def _check_pixels(w, h, src, what="the image"):
    if w * h > MAX_IMAGE_PIXELS:
        raise _Fail(f"{src}: {what} is {w}x{h} px = {w * h / 1e6:.1f} Mpx, more than the budget of "
                    f"{MAX_IMAGE_PIXELS / 1e6:g} Mpx (about {w * h * 165 / 2 ** 30:.1f} GB to measure)")


def _header_size(data, src):
    """``(width, height)`` declared by the image header (nothing is decoded)."""
    from PIL import Image, UnidentifiedImageError
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                     # PIL's DecompressionBombWarning
        try:
            with Image.open(io.BytesIO(data)) as im:
                return im.size
        except Image.DecompressionBombError as exc:         # declares over 2 x PIL's own limit
            n = re.search(r"(\d+) pixels", str(exc))
            size = f"{int(n.group(1)) / 1e6:.1f} Mpx" if n else "far more"
            raise _Fail(f"{src}: the image header declares {size}, more than the budget of "
                        f"{MAX_IMAGE_PIXELS / 1e6:g} Mpx") from None
        except UnidentifiedImageError:
            raise _Fail(f"{src}: cannot read the image (not an image file: {', '.join(IMAGE_SUFFIXES)})") from None
        except (OSError, ValueError, SyntaxError) as exc:   # PIL reports bad headers with these
            raise _Fail(f"{src}: cannot read the image header ({str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__})") from None


def read_image(path):
    """Image file -> ``(H, W)`` grey or ``(H, W, 3)`` RGB array (uint8 or uint16).

    The header is checked against :data:`MAX_IMAGE_PIXELS` before anything is decoded.

    Raises
    ------
    ValueError
        Unreadable or malformed file, or one over the pixel budget (the message names the file).
    """
    p = pathlib.Path(path)
    try:
        data = fileio.read_bytes(p, MAX_IMAGE_BYTES, "image")
        w, h = _header_size(data, p)
        _check_pixels(w, h, p)
        try:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error as exc:
            raise _Fail(f"{p}: cannot decode the image: {str(exc).splitlines()[-1][:160]}") from None
        if img is not None and img.shape[0] * img.shape[1] > MAX_IMAGE_PIXELS:   # header lied
            _check_pixels(img.shape[1], img.shape[0], p)
        return _to_rgb(img, p)
    except (_Fail, fileio.FileError) as exc:
        raise ValueError(str(exc)) from None
