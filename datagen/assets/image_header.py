"""Image size and channels from a file's header, read before any pixel is decoded.

A user asset folder may hold a decompression bomb: a small file that
declares a huge image (a 100 kB PNG of 50 000 x 50 000 px decodes to 10 GB).
``read_header`` reads only the header bytes of PNG (IHDR, and tRNS before
the first IDAT), JPEG (the SOFn marker), BMP (BITMAPINFOHEADER), WebP
(VP8 / VP8L / VP8X), TIFF (the first IFD, through tifffile) and OpenEXR
(the header, through OpenEXR's ``header_only`` read), so a file declaring
more than ``MAX_PIXELS`` is refused without decoding it, and a foreground
without alpha is refused from its header. A file whose header cannot be
parsed is refused as broken.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from datagen.errors import UserError

#: Largest image an asset file may declare: 8192 x 8192 px (a 1 GiB float32 RGBA decode).
MAX_PIXELS = 8192 * 8192


@dataclass(frozen=True)
class ImageHeader:
    """What a file declares: format name, size in px, channel count and whether one is alpha."""

    format: str
    width: int
    height: int
    channels: int
    has_alpha: bool


def read_header(path: Path) -> ImageHeader:
    """Parse ``path``'s header; ``UserError`` if it is unreadable or declares more than ``MAX_PIXELS``."""
    try:
        with open(path, "rb") as stream:
            head = stream.read(64)
            header = _parse(path, head, stream)
    except OSError as exc:
        raise UserError(f"{path}: cannot be read ({exc.strerror}); check the file's permissions") from None
    except (struct.error, IndexError, KeyError):
        header, reason = None, "truncated or invalid header"
    except ValueError as exc:  # tifffile's and OpenEXR's own reasons
        header, reason = None, str(exc)
    else:
        reason = "unrecognised or truncated header"
    if header is None or header.width < 1 or header.height < 1:
        raise UserError(f"{path}: cannot be decoded as an image ({reason}); remove it or re-save it as PNG")
    if header.width * header.height > MAX_PIXELS:
        raise UserError(f"{path}: declares {header.width}x{header.height} px, more than the "
                        f"{MAX_PIXELS // 8192}x8192 limit of asset images (a decompression bomb, or "
                        "simply too large); downscale it first")
    return header


def _parse(path: Path, head: bytes, stream) -> ImageHeader | None:
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return _png(head, stream)
    if head.startswith(b"\xff\xd8"):
        return _jpeg(stream)
    if head.startswith(b"BM"):
        width, height = struct.unpack("<ii", head[18:26])
        bits = struct.unpack("<H", head[28:30])[0]
        return ImageHeader("BMP", width, abs(height), max(bits // 8, 1), bits == 32)
    if head.startswith(b"RIFF") and head[8:12] == b"WEBP":
        return _webp(head)
    if head[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return _tiff(path)
    if head.startswith(b"\x76\x2f\x31\x01"):
        return _exr(path)
    return None


def _png(head: bytes, stream) -> ImageHeader:
    width, height, _, colour_type = struct.unpack(">IIBB", head[16:26])
    channels = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}[colour_type]
    has_alpha = colour_type in (4, 6)
    if colour_type in (0, 2, 3):  # alpha may come from a tRNS chunk, which precedes IDAT
        stream.seek(8)
        while True:
            length, kind = struct.unpack(">I4s", stream.read(8))
            if kind in (b"IDAT", b"IEND"):
                break
            if kind == b"tRNS":
                has_alpha, channels = True, channels + 1
                break
            stream.seek(length + 4, 1)
    return ImageHeader("PNG", width, height, channels, has_alpha)


def _jpeg(stream) -> ImageHeader | None:
    stream.seek(2)
    while True:
        marker = stream.read(2)
        if len(marker) < 2 or marker[0] != 0xFF:
            return None
        if marker[1] in (0xD8, 0x01) or 0xD0 <= marker[1] <= 0xD7:
            continue
        length = struct.unpack(">H", stream.read(2))[0]
        if 0xC0 <= marker[1] <= 0xCF and marker[1] not in (0xC4, 0xC8, 0xCC):
            _, height, width, components = struct.unpack(">BHHB", stream.read(6))
            return ImageHeader("JPEG", width, height, components, False)
        stream.seek(length - 2, 1)


def _webp(head: bytes) -> ImageHeader | None:
    chunk = head[12:16]
    if chunk == b"VP8X":
        flags = head[20]
        width = 1 + int.from_bytes(head[24:27], "little")
        height = 1 + int.from_bytes(head[27:30], "little")
        return ImageHeader("WebP", width, height, 4 if flags & 0x10 else 3, bool(flags & 0x10))
    if chunk == b"VP8L":
        bits = int.from_bytes(head[21:25], "little")
        return ImageHeader("WebP", 1 + (bits & 0x3FFF), 1 + ((bits >> 14) & 0x3FFF),
                           4 if bits >> 28 & 1 else 3, bool(bits >> 28 & 1))
    if chunk == b"VP8 ":
        width, height = struct.unpack("<HH", head[26:30])
        return ImageHeader("WebP", width & 0x3FFF, height & 0x3FFF, 3, False)
    return None


def _tiff(path: Path) -> ImageHeader:
    import tifffile

    try:
        with tifffile.TiffFile(path) as tiff:
            page = tiff.pages[0]
            extra = tuple(int(kind) for kind in page.extrasamples)
            # A sample beyond the colour ones is alpha: associated (1), unassociated (2),
            # unspecified (0), or (as OpenCV writes it) with no ExtraSamples tag at all.
            colour = 3 if int(page.photometric) in (2, 6) else 1  # RGB, YCbCr; else grey or palette
            return ImageHeader("TIFF", int(page.imagewidth), int(page.imagelength),
                               int(page.samplesperpixel), bool(extra) or page.samplesperpixel > colour)
    except tifffile.TiffFileError as exc:
        raise ValueError(str(exc)) from None


def _exr(path: Path) -> ImageHeader:
    import OpenEXR

    try:
        header = OpenEXR.File(str(path), header_only=True).header()
    except Exception as exc:  # OpenEXR raises RuntimeError or its own types on bad headers
        raise ValueError(str(exc)) from None
    (x0, y0), (x1, y1) = header["dataWindow"]
    names = [channel.name for channel in header["channels"]]
    return ImageHeader("OpenEXR", int(x1 - x0 + 1), int(y1 - y0 + 1), len(names), "A" in names)
