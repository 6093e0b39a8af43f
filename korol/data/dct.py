"""The image normalisation the encoder sees, and its orthonormal 2-D DCT-II (paper, Method).

``normalise_rgbd`` maps the stored uint8 RGB-D to float32 in [0, 1] (``rgbd / 255``; the depth
channel is already scaled to its clip range, see ``korol.data.store``). ``dct2`` is the
orthonormal 2-D DCT-II over the last two axes (``scipy.fft.dctn(x, norm="ortho")`` per
channel), ``idct2`` its inverse.
"""

from __future__ import annotations

import numpy as np
from scipy import fft

__all__ = ["dct2", "idct2", "model_input", "normalise_rgbd"]


def normalise_rgbd(rgbd: np.ndarray) -> np.ndarray:
    """Return uint8 RGB-D ``(..., 4, H, W)`` as float32 in [0, 1]."""
    return np.asarray(rgbd, dtype=np.float32) / np.float32(255.0)


def dct2(x: np.ndarray) -> np.ndarray:
    """Return the orthonormal 2-D DCT-II of ``x`` over its last two axes (float32)."""
    return fft.dctn(np.asarray(x, dtype=np.float32), type=2, norm="ortho", axes=(-2, -1))


def idct2(c: np.ndarray) -> np.ndarray:
    """Return the inverse of ``dct2`` (float32)."""
    return fft.idctn(np.asarray(c, dtype=np.float32), type=2, norm="ortho", axes=(-2, -1))


def model_input(rgbd: np.ndarray, dct: np.ndarray | None = None, with_dct: bool = True) -> np.ndarray:
    """Return the encoder's input (..., 4 or 8, H, W) float32 from uint8 RGB-D.

    The channels are ``rgbd / 255`` and, ``with_dct``, its DCT at the store's float16 precision
    (``dct`` if given, as read from a store; else computed here, e.g. from a live render), so a
    live frame gives the encoder exactly what a stored frame does.
    """
    x = normalise_rgbd(rgbd)
    if not with_dct:
        return x
    if dct is None:
        dct = dct2(x).astype(np.float16)
    return np.concatenate([x, np.asarray(dct, dtype=np.float32)], axis=-3)
