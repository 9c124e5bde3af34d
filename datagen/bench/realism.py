"""How close sampled scenes are to photographs, on the statistics that matter for bokeh training.

``datagen bench realism`` samples ``--scenes`` scenes (``--size`` px, the
default recipe's sampler and asset mix) and compares their all-in-focus
images with the photographs bundled in scikit-image
(``datagen.assets.photos.PHOTOGRAPHS``, each shrunk with area averaging so
its shorter side is ``--size``, then centre-cropped: the whole view, framed
like a scene). It does so for the default mix, for the mix of the previous default
(the original procedural families, sizes log-uniform in 1-50 % of the
frame), and for each family alone (that family as the only background, or
the only foreground, with the default mix for the other role).

Statistics, on display luma ``Y' = 0.2126 R' + 0.7152 G' + 0.0722 B'`` of
sRGB-encoded values (the photographs' own encoding):

* **spectrum slope**: the least-squares slope of ``log P(f)`` against
  ``log f``, ``P`` the radially averaged power spectrum of the mean-removed,
  Hann-windowed luma, over ``f`` from 4 cycles per frame to 1/4 cycle per
  px. Photographs lie near -2 (van der Schaaf and van Hateren 1996).
* **gradient tails**: the excess kurtosis ``E[g^4] / E[g^2]^2 - 3`` of the
  horizontal and vertical differences ``g`` of ``log(Y' + 1/255)``: heavy
  tails (large) mean flat regions with hard edges; photographs have many
  small gradients from texture and noise.
* **near depth edge**: the share of pixels within 10 px of a depth edge (a
  pixel whose dominant layer, ``Composite.layer_id``, differs from a
  4-neighbour's).
* **fine structure**: the share of depth-edge pixels where the fractional
  alpha band is wider than 2 px: more than ``2 * 7`` pixels of the 7 x 7
  window around the edge pixel are fractional (the dominant layer's weight
  ``Composite.coverage`` is below 1 - 1/255). A 1 px anti-aliased outline
  fills about 7 of the 49; hair, fur, foliage and translucent edges fill
  more. Photographs have no layers, so these two are scene-only.

Each row reports the median over its images and the range in brackets
(fine structure: pooled over all edge pixels of the row's scenes). The
report also writes a montage (sampled default scenes above the
photographs) next to itself. Its reference photographs are the ones the
``photo`` family and photo textures draw from, so that family's agreement
is partly by construction; the comparison that matters is the mix's.

Reference: A. van der Schaaf, J. H. van Hateren, "Modelling the power
spectra of natural images", Vision Research 36, 1996.
"""
from __future__ import annotations

import statistics
from dataclasses import dataclass, field, replace

import numpy as np

from datagen.bench.report import markdown_table

HELP = "compare sampled scenes with photographs: spectrum, gradient tails, depth edges, fine structure"
SECTION = "realism"
#: The report file of this bench (in the current directory or ``--docs DIR``).
REPORT_FILE = "realism.md"
MONTAGE_FILE = "realism-montage.png"
#: Distance to a depth edge counted as "near", px.
EDGE_BAND = 10
#: Half-side of the window around a depth-edge pixel, px, and the fractional-pixel count that
#: means a band wider than 2 px.
WINDOW_RADIUS = 3
FRACTIONAL = 1.0 - 1.0 / 255.0
#: The families of the previous default (before this bench's mix).
OLD_BACKGROUNDS = ("checkers", "fbm_noise", "fine_texture", "gradient", "night_lights", "shape_clutter",
                   "stripes")
OLD_FOREGROUNDS = ("blob_hard", "blob_holes", "blob_soft", "branches", "hair", "lattice", "polygon")


def add_arguments(parser):
    parser.add_argument("--size", type=int, default=256, help="frame width = height and photo crop, px (default 256)")
    parser.add_argument("--scenes", type=int, default=12, help="scenes per row (default 12)")
    parser.add_argument("--no-families", action="store_true", help="only the default and previous mixes")


@dataclass(frozen=True)
class ImageStats:
    slope: float
    kurtosis: float
    near_edge: float | None = None
    edge_pixels: int = 0
    fine_edge_pixels: int = 0


@dataclass(frozen=True)
class Row:
    label: str
    images: tuple[ImageStats, ...]

    def median(self, name) -> float:
        return statistics.median(getattr(image, name) for image in self.images)

    def span(self, name) -> tuple[float, float]:
        values = [getattr(image, name) for image in self.images]
        return min(values), max(values)

    @property
    def fine_structure(self) -> float:
        edges = sum(image.edge_pixels for image in self.images)
        return sum(image.fine_edge_pixels for image in self.images) / edges if edges else float("nan")


@dataclass(frozen=True)
class RealismResult:
    size: int
    scenes: int
    photographs: Row
    default: Row
    previous: Row
    families: tuple[Row, ...]
    montage_png: bytes = field(repr=False, default=b"")

    def verdict(self) -> list[str]:
        target = self.photographs.median("slope")
        low, high = self.photographs.span("kurtosis")
        slope, kurtosis = self.default.median("slope"), self.default.median("kurtosis")
        return [f"- spectrum slope: default median {slope:.2f}, photographs' median {target:.2f}: "
                f"{'within' if abs(slope - target) <= 0.3 else 'NOT within'} 0.3 "
                f"(difference {slope - target:+.2f}).",
                f"- gradient tails: default median excess kurtosis {kurtosis:.1f}, photographs' range "
                f"{low:.1f}-{high:.1f}: {'inside' if low <= kurtosis <= high else 'NOT inside'} it."]

    def markdown(self) -> str:
        def stat(row, name, digits):
            low, high = row.span(name)
            return f"{row.median(name):.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"

        def scene_row(row):
            return [row.label, stat(row, "slope", 2), stat(row, "kurtosis", 1),
                    f"{100 * row.median('near_edge'):.0f} %", f"{100 * row.fine_structure:.1f} %"]

        header = ["images", "spectrum slope", "gradient excess kurtosis", "px within 10 px of a depth edge",
                  "depth-edge px with fine structure"]
        rows = [[f"photographs ({len(self.photographs.images)})", stat(self.photographs, "slope", 2),
                 stat(self.photographs, "kurtosis", 1), "-", "-"],
                scene_row(self.default), scene_row(self.previous)] + [scene_row(row) for row in self.families]
        return (f"## Sampled scenes against photographs\n\n`datagen bench realism --size {self.size} "
                f"--scenes {self.scenes}`: {self.scenes} scenes per row (seed 0), {self.size}x{self.size} "
                f"px, all-in-focus images; photographs: {len(self.photographs.images)} bundled scikit-image "
                f"photographs, each shrunk to {self.size} px on its shorter side and centre-cropped. "
                f"Median [min, max] per row; fine structure pooled over the row's depth-edge pixels.\n\n"
                f"{markdown_table(header, rows)}\n\nThe default recipe against the done-when targets:\n\n"
                + "\n".join(self.verdict()) +
                f"\n\n![default scenes (top) and photographs (bottom)]({MONTAGE_FILE})\n\n"
                f"Top: the first default scenes; bottom: the photographs (display sRGB).\n")

    def files(self) -> dict[str, bytes]:
        """Files written beside the report."""
        return {MONTAGE_FILE: self.montage_png}


# -- statistics -------------------------------------------------------------

def display_luma(linear_rgb: np.ndarray) -> np.ndarray:
    """Display luma Y' of linear RGB: sRGB-encode (clipped to [0, 1]), then Rec. 709 weights."""
    from datagen.assets.palette import LUMINANCE, linear_to_srgb
    return linear_to_srgb(linear_rgb) @ LUMINANCE


def spectrum_slope(luma: np.ndarray) -> float:
    """Slope of log radially averaged power against log frequency, 4 cycles/frame to 0.25 cycles/px."""
    size = min(luma.shape)
    image = luma[:size, :size].astype(np.float64)
    window = np.outer(np.hanning(size), np.hanning(size))
    power = np.abs(np.fft.fftshift(np.fft.fft2((image - image.mean()) * window))) ** 2
    y, x = np.indices(power.shape) - size // 2
    radius = np.hypot(x, y).round().astype(int)
    sums = np.bincount(radius.ravel(), power.ravel())
    counts = np.bincount(radius.ravel())
    bins = np.arange(4, size // 4 + 1)  # radius r = r cycles per frame = r / size cycles per px
    radial = sums[bins] / counts[bins]
    return float(np.polyfit(np.log(bins), np.log(np.maximum(radial, 1e-30)), 1)[0])


def gradient_kurtosis(luma: np.ndarray) -> float:
    """Excess kurtosis of the horizontal and vertical differences of log(Y' + 1/255)."""
    log_luma = np.log(luma.astype(np.float64) + 1.0 / 255.0)
    g = np.concatenate([np.diff(log_luma, axis=1).ravel(), np.diff(log_luma, axis=0).ravel()])
    g -= g.mean()
    second = np.mean(g * g)
    return float(np.mean(g ** 4) / second ** 2 - 3.0) if second > 0 else float("nan")


def depth_edges(layer_id: np.ndarray) -> np.ndarray:
    """Pixels whose dominant layer differs from a 4-neighbour's (both sides of the edge)."""
    edges = np.zeros(layer_id.shape, bool)
    horizontal = layer_id[:, 1:] != layer_id[:, :-1]
    vertical = layer_id[1:] != layer_id[:-1]
    edges[:, 1:] |= horizontal
    edges[:, :-1] |= horizontal
    edges[1:] |= vertical
    edges[:-1] |= vertical
    return edges


def scene_stats(composite) -> ImageStats:
    import cv2

    luma = display_luma(composite.linear)
    edges = depth_edges(composite.layer_id)
    if edges.any():
        distance = cv2.distanceTransform((~edges).astype(np.uint8), cv2.DIST_L2, 5)
        near = float(np.mean(distance <= EDGE_BAND))
    else:
        near = 0.0
    fractional = (composite.coverage < FRACTIONAL).astype(np.float32)
    side = 2 * WINDOW_RADIUS + 1
    counts = cv2.boxFilter(fractional, -1, (side, side), normalize=False, borderType=cv2.BORDER_CONSTANT)
    fine = edges & (counts > 2 * side)
    return ImageStats(spectrum_slope(luma), gradient_kurtosis(luma), near, int(edges.sum()), int(fine.sum()))


def photo_stats(size: int) -> tuple[Row, list[np.ndarray]]:
    """The reference row: each bundled photograph shrunk and centre-cropped (the linear crops returned too)."""
    import cv2

    from datagen.assets.photos import PHOTOGRAPHS, load_photograph

    images, crops = [], []
    for name in PHOTOGRAPHS:
        image = load_photograph(name)
        height, width = image.shape[:2]
        # The whole view, as a scene frames it: shorter side shrunk to ``size`` (area averaging).
        scale = size / min(height, width)
        if scale < 1:
            image = cv2.resize(image, (max(size, round(width * scale)), max(size, round(height * scale))),
                               interpolation=cv2.INTER_AREA)
            height, width = image.shape[:2]
        y0, x0 = (height - size) // 2, (width - size) // 2
        crop = np.ascontiguousarray(image[y0:y0 + size, x0:x0 + size])
        luma = display_luma(crop)
        images.append(ImageStats(spectrum_slope(luma), gradient_kurtosis(luma)))
        crops.append(crop)
    return Row("photographs", tuple(images)), crops


def _montage(scenes: list[np.ndarray], photos: list[np.ndarray], tile: int = 128, count: int = 6) -> bytes:
    import cv2

    from datagen.assets.palette import linear_to_srgb

    def strip(images):
        tiles = [cv2.resize(image, (tile, tile), interpolation=cv2.INTER_AREA) for image in images[:count]]
        tiles += [np.zeros((tile, tile, 3), np.float32)] * (count - len(tiles))
        return np.concatenate(tiles, axis=1)
    board = np.concatenate([strip(scenes), strip(photos)], axis=0)
    display = np.round(255 * linear_to_srgb(board)).astype(np.uint8)
    ok, encoded = cv2.imencode(".png", np.ascontiguousarray(display[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return encoded.tobytes()


def measure(args, progress=lambda line: None) -> RealismResult:
    from datagen.assets import load_library
    from datagen.errors import UserError
    from datagen.pipeline.recipe import load_recipe, sampler_config
    from datagen.sampler import sample_scene

    if args.scenes < 1 or args.size < 32:
        raise UserError("--scenes must be >= 1 and --size >= 32 px")
    recipe = load_recipe("default", size=args.size)
    config = sampler_config(recipe)
    arguments = recipe.assets.library_arguments()
    default_library = load_library(**arguments)
    composites = []

    def row(label, library, sampler=config, keep=False) -> Row:
        images = []
        for index in range(args.scenes):
            composite = sample_scene(sampler, 0, index, library).composite
            images.append(scene_stats(composite))
            if keep:
                composites.append(composite.linear)
        result = Row(label, tuple(images))
        progress(f"{label}: slope {result.median('slope'):.2f}, kurtosis {result.median('kurtosis'):.1f}, "
                 f"near edge {100 * result.median('near_edge'):.0f} %, fine {100 * result.fine_structure:.1f} %")
        return result

    photographs, photo_crops = photo_stats(args.size)
    progress(f"photographs: slope {photographs.median('slope'):.2f}, kurtosis {photographs.median('kurtosis'):.1f}")
    default = row("default recipe", default_library, keep=True)
    bundled = load_library()
    # The previous default: the original families at their spec weights, the old size distribution.
    old_weights = {"background_weights": {f.name: f.weight * (f.name in OLD_BACKGROUNDS) for f in bundled.backgrounds},
                   "foreground_weights": {f.name: f.weight * (f.name in OLD_FOREGROUNDS) for f in bundled.foregrounds}}
    previous = row("previous default (original families, sizes 1-50 %)", load_library(**old_weights),
                   replace(config, foreground_size=(0.01, 0.5), foreground_size_power=1.0))
    families = []
    if not args.no_families:
        for role, sources in (("background", bundled.backgrounds), ("foreground", bundled.foregrounds)):
            for family in sources:
                alone = {**arguments, f"{role}_weights": {f.name: float(f.name == family.name) for f in sources}}
                families.append(row(f"{role} `{family.name}` alone", load_library(**alone)))
    return RealismResult(args.size, args.scenes, photographs, default, previous, tuple(families),
                         _montage(composites, photo_crops))
