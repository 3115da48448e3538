"""Procedural textures for the synthetic scenes (wood, fabric, plush, floor) and AprilTag images.

All functions are pure: a seed in, an RGB uint8 image (H, W, 3) out. Nothing is read from disk.
"""

from __future__ import annotations

import cv2
import numpy as np


def _smooth_noise(rng: np.random.Generator, h: int, w: int, scale: int) -> np.ndarray:
    """Value noise in [0, 1] with features about ``scale`` pixels wide."""
    small = rng.random((max(2, h // scale), max(2, w // scale))).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 1)


def wood(seed: int, size: int = 512, base=(150, 105, 65)) -> np.ndarray:
    """A wood-grain table top: long grain lines with ring waves, knots and fine noise."""
    rng = np.random.default_rng(seed)
    h = w = size
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    warp = 18.0 * _smooth_noise(rng, h, w, 96) + 4.0 * _smooth_noise(rng, h, w, 24)
    rings = 0.5 + 0.5 * np.sin((y + warp) * (2 * np.pi / rng.uniform(9, 15)))
    grain = _smooth_noise(rng, h, w, 3)
    shade = 0.78 + 0.16 * rings + 0.08 * grain + 0.06 * _smooth_noise(rng, h, w, 160)
    base = np.array(base, dtype=np.float32) * rng.uniform(0.85, 1.15, 3)
    img = shade[..., None] * base[None, None, :]
    return img.clip(0, 255).astype(np.uint8)


def fabric(seed: int, rgb, size: int = 256, fuzz: float = 0.25) -> np.ndarray:
    """A fuzzy plush or cloth texture around colour ``rgb`` (0..255)."""
    rng = np.random.default_rng(seed)
    n = 0.6 * _smooth_noise(rng, size, size, 2) + 0.4 * _smooth_noise(rng, size, size, 8)
    shade = 1.0 - fuzz / 2 + fuzz * n
    img = shade[..., None] * np.asarray(rgb, dtype=np.float32)[None, None, :]
    return img.clip(0, 255).astype(np.uint8)


def speckle(seed: int, rgb, size: int = 256, amount: float = 0.08) -> np.ndarray:
    """A faint speckled surface (painted cardboard, floor, wall)."""
    rng = np.random.default_rng(seed)
    n = _smooth_noise(rng, size, size, 4) * 0.5 + _smooth_noise(rng, size, size, 32) * 0.5
    shade = 1.0 - amount / 2 + amount * n
    img = shade[..., None] * np.asarray(rgb, dtype=np.float32)[None, None, :]
    return img.clip(0, 255).astype(np.uint8)


def skin(seed: int, rgb, size: int = 128) -> np.ndarray:
    """A skin texture: the tone ``rgb`` with faint blotches."""
    return fabric(seed, rgb, size=size, fuzz=0.10)


def apriltag_image(tag_id: int, px_per_bit: int = 16, margin_bits: int = 1) -> np.ndarray:
    """An AprilTag 36h11 marker as RGB uint8 with a white quiet zone of ``margin_bits`` bits.

    The black square (8 x 8 bits for 36h11 with its border) is the tag's size; the image is
    (8 + 2 margin) bits wide. Row 0 is the tag's top edge as the AprilTag project prints it (the frame
    of the AprilTag library and ViSP). OpenCV's aruco dictionary holds these codes turned by 180
    degrees, so its drawing is turned back here.
    """
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    marker = np.ascontiguousarray(np.rot90(cv2.aruco.generateImageMarker(dictionary, tag_id, 8 * px_per_bit, borderBits=1), 2))
    pad = margin_bits * px_per_bit
    img = cv2.copyMakeBorder(marker, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    return np.repeat(img[..., None], 3, axis=2)
