"""User asset folders: real photographs and matted objects, the paper's setting (Sec. 3 (i)).

``--backgrounds DIR`` takes RGB images; ``--foregrounds DIR`` takes RGBA
images (matted objects). Formats: PNG, JPEG (backgrounds only: no alpha),
TIFF, OpenEXR, BMP, WebP; 8- and 16-bit integer or 16/32-bit float pixels;
grey images are repeated to RGB. Files with other suffixes, and hidden
files, are ignored.

Colour: integer pixels are sRGB-encoded and decoded with the exact sRGB
curve (``srgb_to_linear``, IEC 61966-2-1); float pixels (EXR, float TIFF)
are linear light and used as stored (negative values clipped to 0).

Alpha (``alpha_mode``): ``"straight"`` (unassociated, as PNG stores it and
matting datasets ship it) or ``"premultiplied"`` (associated). ``"auto"``
(the default) takes what the format declares: OpenEXR is premultiplied (the
OpenEXR convention), a TIFF follows its ExtraSamples tag (1 = associated),
everything else is straight. A premultiplied integer file holds
``alpha * encoded colour`` (as image editors premultiply): it is divided by
alpha, decoded, and premultiplied again in linear light; a premultiplied
float file is used as stored. Layers always hold premultiplied linear RGBA.

Every file is checked when the folder is opened, before any scene is
built: its header first (``image_header``: size limit against
decompression bombs, alpha present for a foreground), then one full decode
(corrupt data, alpha 0 everywhere). Each problem is one ``UserError`` line
naming the file. Each file's sha256 is recorded, and every layer made from a
file names it and its checksum (``source``).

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

from datagen.assets.image_header import ImageHeader, read_header
from datagen.assets.palette import srgb_to_linear
from datagen.dataset.index import file_sha256
from datagen.errors import UserError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".bmp", ".webp")
ALPHA_MODES = ("auto", "straight", "premultiplied")


def decode(path: Path, role: str, alpha_mode: str = "auto") -> np.ndarray:
    """Linear RGB (background) or premultiplied linear RGBA (foreground), float32, from ``path``."""
    header = _checked_header(path, role)
    pixels, is_float = _read_pixels(path, header)
    if not np.all(np.isfinite(pixels)):
        raise UserError(f"{path}: holds NaN or infinite values; re-save it with finite pixels")
    colour = np.maximum(pixels[..., :3], 0.0)
    if role == "background":
        return np.ascontiguousarray(colour if is_float else srgb_to_linear(colour), dtype=np.float32)
    alpha = np.clip(pixels[..., 3], 0.0, 1.0)
    if not alpha.any():
        raise UserError(f"{path}: alpha is 0 everywhere; the foreground would be invisible")
    if alpha_mode == "auto":
        premultiplied = header.format == "OpenEXR" or _tiff_associated(path, header)
    else:
        premultiplied = alpha_mode == "premultiplied"
    if is_float:
        linear = colour if premultiplied else colour * alpha[..., None]
    else:
        if premultiplied:
            colour = np.where(alpha[..., None] > 0, colour / np.maximum(alpha[..., None], 1e-12), 0.0)
        linear = srgb_to_linear(colour) * alpha[..., None]
    rgba = np.empty(pixels.shape[:2] + (4,), np.float32)
    rgba[..., :3] = linear
    rgba[..., 3] = alpha
    return rgba


def _checked_header(path: Path, role: str) -> ImageHeader:
    header = read_header(path)
    if role == "foreground" and not header.has_alpha:
        raise UserError(f"{path}: a foreground needs an alpha channel (RGBA PNG, TIFF or EXR); "
                        f"this image has {header.channels} channel(s) and no alpha")
    return header


def _tiff_associated(path: Path, header: ImageHeader) -> bool:
    if header.format != "TIFF":
        return False
    import tifffile
    with tifffile.TiffFile(path) as tiff:
        return tuple(int(kind) for kind in tiff.pages[0].extrasamples)[:1] == (1,)


def _read_pixels(path: Path, header: ImageHeader) -> tuple[np.ndarray, bool]:
    """(H, W, 3 or 4) float32 RGB(A), integers scaled to [0, 1], and whether the file held floats."""
    if header.format == "OpenEXR":
        import OpenEXR
        try:
            with OpenEXR.File(str(path)) as exr:
                channels = {name: channel.pixels for name, channel in exr.channels().items()}
        except Exception as exc:  # OpenEXR's own exception types on corrupt data
            raise UserError(f"{path}: cannot be decoded as OpenEXR ({exc}); re-save it") from None
        image = channels.get("RGBA", channels.get("RGB"))
        if image is None and "Y" in channels:
            image = np.repeat(channels["Y"][..., None], 3, axis=2)
            if "A" in channels:
                image = np.concatenate([image, channels["A"][..., None]], axis=2)
        if image is None:
            raise UserError(f"{path}: an EXR asset needs R, G, B (and A) channels or Y; "
                            f"it has {', '.join(sorted(channels))}")
        return image.astype(np.float32), True
    if header.format == "TIFF":
        import tifffile
        try:
            image = tifffile.imread(path)
        except Exception as exc:  # tifffile raises several types on corrupt data
            raise UserError(f"{path}: cannot be decoded as TIFF ({exc}); re-save it") from None
    else:
        # OpenCV logs its own decoder errors to stderr; the one line below replaces them.
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
        try:
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        finally:
            cv2.utils.logging.setLogLevel(level)
        if image is None:
            raise UserError(f"{path}: cannot be decoded as an image (empty, corrupt or unsupported file); "
                            "remove it or re-save it as PNG")
        if image.ndim == 3:  # OpenCV's BGR(A) to RGB(A)
            image = image[..., [2, 1, 0, 3][:image.shape[2]]]
    if image.ndim == 2:
        image = image[..., None]
    if image.ndim != 3 or image.shape[2] not in (1, 2, 3, 4):
        raise UserError(f"{path}: {image.shape} pixels; use a single-page grey, RGB or RGBA image")
    if image.shape[2] <= 2:  # grey (+ alpha) to RGB(A)
        image = np.concatenate([np.repeat(image[..., :1], 3, axis=2), image[..., 1:]], axis=2)
    if image.dtype in (np.uint8, np.uint16):
        return image.astype(np.float32) / float(np.iinfo(image.dtype).max), False
    if image.dtype in (np.float16, np.float32):
        return image.astype(np.float32), True
    raise UserError(f"{path}: {image.dtype} pixels; use 8- or 16-bit integer or 16/32-bit float images")


@functools.lru_cache(maxsize=16)
def _cached(path: Path, role: str, alpha_mode: str) -> np.ndarray:
    return decode(path, role, alpha_mode)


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
    """The images of one user folder, used as one asset source of ``role``.

    ``checksums`` holds each path's sha256, in the order of ``paths``.
    """

    name: str
    role: str
    paths: tuple[Path, ...]
    checksums: tuple[str, ...]
    alpha_mode: str = "auto"
    weight: float = 1.0

    def generate(self, rng: np.random.Generator, width: int, height: int) -> tuple[np.ndarray, dict, dict]:
        """One image fitted to ``width x height``: (array, what was drawn, its source file and sha256).

        A background is scaled to cover the box (times a random zoom in
        [1, 1.5]), mirrored left-right with probability 1/2 and cropped at a
        random place. A foreground is scaled to fit inside the box keeping
        its aspect ratio, so it may be smaller on one side.
        """
        pick = int(rng.integers(len(self.paths)))
        path = self.paths[pick]
        source = {"kind": "file", "folder": str(path.parent), "file": path.name, "sha256": self.checksums[pick]}
        image = _cached(path, self.role, self.alpha_mode)
        source_height, source_width = image.shape[:2]
        if self.role == "foreground":
            scale = min(width / source_width, height / source_height)
            size = (max(1, round(source_width * scale)), max(1, round(source_height * scale)))
            return _resize(image, *size), {"scale": scale}, source
        scale = max(width / source_width, height / source_height) * rng.uniform(1.0, 1.5)
        flip = bool(rng.integers(2))
        scaled_width = max(width, round(source_width * scale))
        scaled_height = max(height, round(source_height * scale))
        x0 = int(rng.integers(scaled_width - width, endpoint=True))
        y0 = int(rng.integers(scaled_height - height, endpoint=True))
        scaled = _resize(image[:, ::-1] if flip else image, scaled_width, scaled_height)
        return np.ascontiguousarray(scaled[y0:y0 + height, x0:x0 + width]), \
            {"scale": scale, "crop": [x0, y0], "flip": flip}, source


def open_folder(folder: str | Path, role: str, alpha_mode: str = "auto") -> UserImages:
    """Check every image of ``folder`` (header, then one decode) and return the source."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"--{role}s {folder}: no such folder")
    if alpha_mode not in ALPHA_MODES:
        raise UserError(f"alpha mode {alpha_mode!r}: use one of {', '.join(ALPHA_MODES)}")
    paths = tuple(sorted(p for p in folder.iterdir()
                         if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")))
    if not paths:
        raise UserError(f"--{role}s {folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
    for path in paths:  # every header first: a bomb or a missing alpha is refused before any decode
        _checked_header(path, role)
    for path in paths:
        _cached(path, role, alpha_mode)
    checksums = tuple(file_sha256(path) for path in paths)
    return UserImages(f"user:{folder.name}", role, paths, checksums, alpha_mode)
