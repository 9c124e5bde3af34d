"""User asset folders: real photographs and matted objects instead of the procedural families.

``--backgrounds DIR`` takes any RGB images; ``--foregrounds DIR`` takes RGBA
PNGs with straight (unpremultiplied) alpha, as matting datasets ship them.
Files are read with OpenCV; 8- and 16-bit images are supported. Colour is
display-referred and linearised with gamma 2.2 (``ASSET_GAMMA``); alpha is
coverage and is used as stored. Foregrounds are then premultiplied.

Every file is decoded once when the folder is opened, so a corrupt, empty or
wrong-mode file is refused up front with one line naming it (``UserError``),
before any output is written. Files with other suffixes are ignored.

Resizing (the sampler's "random resizing" for these assets) uses area
averaging to shrink and bilinear interpolation to enlarge, on linear,
premultiplied values, which is the correct way to resample light and
coverage.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from datagen.assets.palette import linearise
from datagen.errors import UserError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")


def _decode(path: Path, role: str) -> np.ndarray:
    """Linear RGB (background) or premultiplied linear RGBA (foreground), float32."""
    flags = cv2.IMREAD_UNCHANGED if role == "foreground" else cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH
    # OpenCV logs its own decoder errors to stderr; the one line below replaces them.
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        image = cv2.imread(str(path), flags)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if image is None:
        raise UserError(f"{path}: cannot be decoded as an image (empty, corrupt or unsupported file); "
                        "remove it or re-save it as PNG")
    if image.dtype not in (np.uint8, np.uint16):
        raise UserError(f"{path}: {image.dtype} pixels; use 8- or 16-bit images")
    scale = float(np.iinfo(image.dtype).max)
    if role == "foreground":
        if image.ndim != 3 or image.shape[2] != 4:
            channels = 1 if image.ndim == 2 else image.shape[2]
            raise UserError(f"{path}: a foreground needs an alpha channel (RGBA PNG); "
                            f"this image has {channels} channel(s)")
        alpha = image[..., 3].astype(np.float32) / scale
        if not alpha.any():
            raise UserError(f"{path}: alpha is 0 everywhere; the foreground would be invisible")
        rgba = np.empty(image.shape, np.float32)
        rgba[..., :3] = linearise(image[..., 2::-1].astype(np.float32) / scale) * alpha[..., None]
        rgba[..., 3] = alpha
        return rgba
    return linearise(image[..., ::-1].astype(np.float32) / scale)


@functools.lru_cache(maxsize=16)
def _cached(path: Path, role: str) -> np.ndarray:
    return _decode(path, role)


def _resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    shrinking = width * height < image.shape[0] * image.shape[1]
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    resized = cv2.resize(image, (width, height), interpolation=interpolation).reshape(
        height, width, image.shape[2])
    if resized.shape[2] == 4:
        np.clip(resized[..., 3], 0.0, 1.0, out=resized[..., 3])  # interpolation rounds past 1
    return resized


@dataclass(frozen=True)
class UserImages:
    """The images of one user folder, used as one asset source of ``role``."""

    name: str
    role: str
    paths: tuple[Path, ...]
    weight: float = 1.0

    def generate(self, rng: np.random.Generator, width: int, height: int) -> tuple[np.ndarray, dict]:
        """One image, fitted to ``width x height``; return it and what was drawn.

        A background is scaled to cover the box (times a random zoom in
        [1, 1.5]) and cropped at a random place. A foreground is scaled to fit
        inside the box keeping its aspect ratio, so it may be smaller on one side.
        """
        path = self.paths[int(rng.integers(len(self.paths)))]
        image = _cached(path, self.role)
        source_height, source_width = image.shape[:2]
        if self.role == "foreground":
            scale = min(width / source_width, height / source_height)
            size = (max(1, round(source_width * scale)), max(1, round(source_height * scale)))
            return _resize(image, *size), {"file": path.name, "scale": scale}
        scale = max(width / source_width, height / source_height) * rng.uniform(1.0, 1.5)
        scaled_width = max(width, round(source_width * scale))
        scaled_height = max(height, round(source_height * scale))
        x0 = int(rng.integers(scaled_width - width, endpoint=True))
        y0 = int(rng.integers(scaled_height - height, endpoint=True))
        scaled = _resize(image, scaled_width, scaled_height)
        return np.ascontiguousarray(scaled[y0:y0 + height, x0:x0 + width]), \
            {"file": path.name, "scale": scale, "crop": [x0, y0]}


def open_folder(folder: str | Path, role: str) -> UserImages:
    """Check every image of ``folder`` (decoding each once) and return the source."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"--{role}s {folder}: no such folder")
    paths = tuple(sorted(p for p in folder.iterdir()
                         if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")))
    if not paths:
        raise UserError(f"--{role}s {folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
    for path in paths:
        _cached(path, role)
    return UserImages(f"user:{folder.name}", role, paths)
