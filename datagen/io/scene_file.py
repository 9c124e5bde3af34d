"""The scene file format: a JSON description with layer images beside it as EXR.

The format is specified in ``docs/scene-format.md``; in short::

    {"format": "bokeh-datagen-scene", "version": 1,
     "width": W, "height": H,
     "lens": {"K": ..., "focus_disparity": ..., "gamma": ..., "aperture": {...}},  # optional
     "layers": [ nearest first, each either
        {"image": "x.exr", "size": [w, h], "offset": [x0, y0], "disparity_plane": [a, b, c]}
        {"fill": [r, g, b, alpha], "size": [w, h], "offset": [x0, y0], "disparity_plane": [a, b, c]} ],
     "metadata": {...}}                                                              # optional

Layer images are EXR files with channels R, G, B, A: premultiplied linear
RGBA (the ``renderers.Layer`` convention, see ``docs/conventions.md``). A
``fill`` is a constant layer written by hand; its colour is given *straight*
(not premultiplied) in linear light and is premultiplied by its alpha on load.

Loading validates once, here at the boundary: every problem is reported as
one line naming the file and the JSON path of the field (``layers[1].image``)
with ``InvalidInput`` (bad content) or ``UserError`` (a file that cannot be
read). Sizes are checked against ``datagen.limits`` before anything is
allocated: the file (a regular file, at most ``SCENE_FILE_BYTES``, nesting
at most ``JSON_DEPTH``), the frame, each layer's grid and all of them
together, offsets, fill colours, blades and rotation; a layer image's size
is read from its header before its pixels. Layer images must lie inside the
scene file's folder (after resolving ``..`` and links) unless the caller
passes ``allow_outside_images=True``. Saving writes the layer EXRs first and the JSON last, each atomically,
so a scene file never points at missing or partial images.
"""
from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np

from datagen import limits
from datagen.errors import UserError
from datagen.io.atomic import write_text_atomic
from datagen.io.exr import read_exr, read_exr_size, write_exr
from renderers.errors import InvalidInput
from renderers.scene import Aperture, Layer, Lens, Scene

FORMAT = "bokeh-datagen-scene"
VERSION = 1

_TOP_FIELDS = {"format", "version", "width", "height", "lens", "layers", "metadata"}
_REQUIRED_TOP = ("width", "height", "layers")
_LAYER_FIELDS = {"name", "image", "fill", "size", "offset", "disparity_plane"}
_LENS_FIELDS = {"K", "focus_disparity", "gamma", "aperture"}
_APERTURE_FIELDS = {"blades", "rotation"}


def layer_image_name(scene_path: str | os.PathLike, index: int) -> str:
    """File name (beside the JSON) that ``save_scene`` gives layer ``index``."""
    return f"{Path(scene_path).stem}_layer{index:02d}.exr"


def save_scene(path_json: str | os.PathLike, scene: Scene, lens: Lens | None = None,
               metadata: dict | None = None) -> Path:
    """Write ``scene`` (and ``lens``, ``metadata`` if given) to ``path_json`` plus one EXR per layer.

    ``metadata`` is any JSON-serialisable dict (e.g. the sampler's drawn
    parameters); ``load_scene`` does not interpret it. Returns the JSON path.
    """
    path_json = Path(path_json)
    layers = []
    for index, layer in enumerate(scene.layers):
        image_name = layer_image_name(path_json, index)
        write_exr(path_json.parent / image_name, {"RGBA": layer.rgba})
        entry = {"image": image_name, "size": [layer.width, layer.height],
                 "offset": list(layer.offset), "disparity_plane": list(layer.disparity_plane)}
        if layer.name:
            entry = {"name": layer.name, **entry}
        layers.append(entry)
    document = {"format": FORMAT, "version": VERSION, "width": scene.width, "height": scene.height}
    if lens is not None:
        document["lens"] = lens.to_dict()
    document["layers"] = layers
    if metadata is not None:
        document["metadata"] = metadata
    try:
        text = json.dumps(document, indent=2, allow_nan=False)
    except ValueError as exc:
        raise InvalidInput(f"{path_json}: metadata is not JSON-serialisable without NaN: {exc}") from None
    write_text_atomic(path_json, text + "\n")
    return path_json


def load_scene(path_json: str | os.PathLike, allow_outside_images: bool = False
               ) -> tuple[Scene, Lens | None]:
    """Read and validate a scene file; return the scene and its lens (None if absent).

    ``allow_outside_images``: accept layer images outside the scene file's folder.
    """
    path_json = Path(path_json)
    data = limits.read_regular_file(path_json, limits.SCENE_FILE_BYTES, "scene file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"scene file {path_json} is not UTF-8 text ({exc})") from None
    limits.check_json_depth(f"scene file {path_json}", text)
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInput(f"{path_json}: not valid JSON ({exc})") from None
    reader = _Reader(path_json, allow_outside_images)
    scene, lens = reader.scene(document), reader.lens(document)
    if lens is not None:
        try:
            scene.validate_for(lens)
        except InvalidInput as exc:
            raise InvalidInput(f"{path_json}: {_json_paths(str(exc))}") from None
    return scene, lens


class _Reader:
    """Field-by-field validation; every message starts with the file and the JSON path."""

    def __init__(self, path_json: Path, allow_outside_images: bool = False):
        self.path = path_json
        self.allow_outside_images = allow_outside_images
        self.texels = 0  # over the layers read so far (limits.SCENE_TEXELS)

    def fail(self, where: str, problem: str):
        raise InvalidInput(f"{self.path}: {where}: {problem}")

    def fields(self, obj, where: str, allowed: set[str], required=()):
        if not isinstance(obj, dict):
            self.fail(where or "top level", f"must be a JSON object, got {type(obj).__name__}")
        unknown = sorted(set(obj) - allowed)
        if unknown:
            self.fail(f"{where}.{unknown[0]}" if where else unknown[0],
                      f"unknown field; allowed fields are {', '.join(sorted(allowed))}")
        for name in required:
            if name not in obj:
                self.fail(f"{where}.{name}" if where else name, "missing required field")

    def number(self, value, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(where, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            self.fail(where, f"must be finite, got {value!r}")
        return float(value)

    def integer(self, value, where: str, minimum: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(where, f"must be an integer, got {value!r}")
        if minimum is not None and value < minimum:
            self.fail(where, f"must be >= {minimum}, got {value}")
        return value

    def vector(self, value, length: int, where: str, kind) -> list:
        if not isinstance(value, list) or len(value) != length:
            self.fail(where, f"must be a list of {length} numbers, got {value!r}")
        return [kind(item, f"{where}[{i}]") for i, item in enumerate(value)]

    # -- top level --------------------------------------------------------
    def scene(self, document) -> Scene:
        self.fields(document, "", _TOP_FIELDS, _REQUIRED_TOP)
        if document.get("format", FORMAT) != FORMAT:
            self.fail("format", f"must be {FORMAT!r}, got {document['format']!r}")
        if document.get("version", VERSION) != VERSION:
            self.fail("version", f"this reader knows version {VERSION}, got {document['version']!r}")
        if "metadata" in document and not isinstance(document["metadata"], dict):
            self.fail("metadata", "must be a JSON object")
        width = self.integer(document["width"], "width", minimum=1)
        height = self.integer(document["height"], "height", minimum=1)
        limits.check_frame(str(self.path), width, height)
        entries = document["layers"]
        if not isinstance(entries, list) or not entries:
            self.fail("layers", "must be a non-empty list of layers, nearest first")
        layers = tuple(self.layer(entry, f"layers[{i}]") for i, entry in enumerate(entries))
        try:
            return Scene(width, height, layers)
        except InvalidInput as exc:
            # Scene names layers by index, which is their JSON path already.
            raise InvalidInput(f"{self.path}: {_json_paths(str(exc))}") from None

    def lens(self, document) -> Lens | None:
        if "lens" not in document:
            return None
        spec = document["lens"]
        self.fields(spec, "lens", _LENS_FIELDS, ("K", "focus_disparity"))
        values = {name: self.number(spec[name], f"lens.{name}")
                  for name in ("K", "focus_disparity", "gamma") if name in spec}
        aperture = Aperture()
        if "aperture" in spec:
            self.fields(spec["aperture"], "lens.aperture", _APERTURE_FIELDS)
            blades = self.integer(spec["aperture"].get("blades", 0), "lens.aperture.blades")
            rotation = self.number(spec["aperture"].get("rotation", 0.0), "lens.aperture.rotation")
            limits.BLADES.check(f"{self.path}: lens.aperture.blades", blades)
            limits.ROTATION.check(f"{self.path}: |lens.aperture.rotation|", abs(rotation))
            try:
                aperture = Aperture(blades, rotation)
            except InvalidInput as exc:
                raise InvalidInput(f"{self.path}: lens.{exc}") from None
        try:
            return Lens(aperture=aperture, **values)
        except InvalidInput as exc:
            raise InvalidInput(f"{self.path}: {exc}") from None  # Lens names the field already

    # -- layers -----------------------------------------------------------
    def layer(self, entry, where: str) -> Layer:
        self.fields(entry, where, _LAYER_FIELDS, ("disparity_plane",))
        if ("image" in entry) == ("fill" in entry):
            self.fail(where, 'give exactly one of "image" (an EXR file) or "fill" (a constant colour)')
        name = entry.get("name", "")
        if not isinstance(name, str):
            self.fail(f"{where}.name", "must be a string")
        offset = tuple(self.vector(entry.get("offset", [0, 0]), 2, f"{where}.offset", self.integer))
        for axis, value in zip("xy", offset):
            limits.COORDINATE.check(f"{self.path}: {where}.offset {axis}", abs(value))
        plane = tuple(self.vector(entry["disparity_plane"], 3, f"{where}.disparity_plane", self.number))
        size = None
        if "size" in entry:
            size = self.vector(entry["size"], 2, f"{where}.size",
                               lambda v, w: self.integer(v, w, minimum=1))
            self.count_texels(f"{where}.size", *size)
        if "fill" in entry:
            if size is None:
                self.fail(f"{where}.size", 'missing required field: a "fill" layer needs [width, height]')
            rgba = self.fill(entry["fill"], size, f"{where}.fill")
        else:
            rgba = self.image(entry["image"], size, f"{where}.image")
        try:
            return Layer(rgba, offset, plane, name)
        except InvalidInput as exc:
            self.fail(where, str(exc).removeprefix("layer: "))

    def fill(self, value, size, where: str) -> np.ndarray:
        red, green, blue, alpha = self.vector(value, 4, where, self.number)
        if min(red, green, blue) < 0.0:
            self.fail(where, "colour must be linear light >= 0")
        limits.COLOUR.check(f"{self.path}: {where}", max(red, green, blue))
        if not 0.0 <= alpha <= 1.0:
            self.fail(f"{where}[3]", f"alpha {alpha} is outside [0, 1]")
        width, height = size
        rgba = np.empty((height, width, 4), np.float32)
        rgba[...] = (red * alpha, green * alpha, blue * alpha, alpha)  # straight -> premultiplied
        return rgba

    def image(self, value, size, where: str) -> np.ndarray:
        if not isinstance(value, str) or not value:
            self.fail(where, "must be a file name relative to the scene file")
        image_path = self.path.parent / value
        folder = self.path.parent.resolve()
        if not self.allow_outside_images and not image_path.resolve().is_relative_to(folder):
            raise UserError(f"{self.path}: {where}: {value!r} lies outside the scene file's folder "
                            f"{folder}; move it beside the scene file, or pass --allow-outside-images")
        if not image_path.is_file():
            raise UserError(f"{self.path}: {where}: file {value!r} not found beside the scene file "
                            f"(looked for {image_path})")
        limits.IMAGE_BYTES.check(f"{self.path}: {where}: {value!r} size", image_path.stat().st_size)
        try:
            header_width, header_height = read_exr_size(image_path)
        except Exception as exc:  # noqa: BLE001 - OpenEXR raises bare RuntimeError on corrupt files
            raise UserError(f"{self.path}: {where}: {value!r} is not a readable EXR ({exc})") from None
        if size is None:
            self.count_texels(f"{where} ({value!r})", header_width, header_height)
        elif [header_width, header_height] != size:  # size was counted; the header must agree
            self.fail(where, f"{value!r} is {header_width}x{header_height} but size says "
                             f"{size[0]}x{size[1]}; fix size or the image")
        try:
            channels, _ = read_exr(image_path)
        except Exception as exc:  # noqa: BLE001 - OpenEXR raises bare RuntimeError on corrupt files
            raise UserError(f"{self.path}: {where}: {value!r} is not a readable EXR ({exc})") from None
        rgba = channels.get("RGBA")
        if rgba is None or rgba.ndim != 3 or rgba.shape[2] != 4:
            self.fail(where, f"{value!r} needs channels R, G, B, A (premultiplied linear RGBA); "
                             f"found {', '.join(sorted(channels)) or 'none'}")
        if [rgba.shape[1], rgba.shape[0]] != [header_width, header_height]:
            self.fail(where, f"{value!r}: its pixels do not match its header's data window")
        rgba = rgba.astype(np.float32, copy=False)
        brightest = float(np.max(rgba[..., :3], initial=0.0))
        if math.isfinite(brightest):  # NaN and inf are refused by Layer, naming them
            limits.COLOUR.check(f"{self.path}: {where}: {value!r} linear light", brightest)
        return rgba

    def count_texels(self, where: str, width: int, height: int) -> None:
        """Check one layer's grid and the scene's running total of texels, before allocating."""
        limits.LAYER_PIXELS.check(f"{self.path}: {where}: width x height", width * height)
        self.texels += width * height
        limits.SCENE_TEXELS.check(f"{self.path}: texels over layers[0..] up to {where}", self.texels)


def _json_paths(message: str) -> str:
    """Rewrite ``Scene``'s layer indices ('layers 0 and 1', 'layer 1 (') into JSON paths."""
    message = re.sub(r"^layers (\d+) and (\d+)", r"layers[\1] and layers[\2]", message)
    return re.sub(r"^layer (\d+) \(", r"layers[\1] (", message)
