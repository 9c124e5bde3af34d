"""Looking at built scenes: per-channel statistics and a labelled contact sheet (``datagen inspect``).

The sheet shows display values: the all-in-focus image at the first
variant's gamma, disparity in grey (0 far = black, 1 near = white), the layer ids and
their coverage, then
one row per variant: ground truth and classical output (display, clipped to
[0, 1] for viewing only), the error map ([0, 1]) and the signed defocus
(diverging colours, +-K; red = in front of the focal plane).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from datagen.dataset.layout import SCENE_FILE
from datagen.io.atomic import atomic_path
from datagen.io.exr import read_exr
from renderers.color import to_display

_TYPES = {np.float16: "HALF", np.float32: "FLOAT", np.uint32: "UINT"}


def channel_rows(path: str | os.PathLike) -> list[dict]:
    """One row per channel group of an EXR stack: channel, type, size, min, max, mean, NaN count."""
    channels, _ = read_exr(path)
    rows = []
    for name, array in sorted(channels.items()):
        values = array.astype(np.float64)
        finite = values[np.isfinite(values)]
        suffix = {3: " (RGB)", 4: " (RGBA)"}.get(array.shape[2] if array.ndim == 3 else 0, "")
        rows.append({"channel": name + suffix, "type": _TYPES.get(array.dtype.type, str(array.dtype)),
                     "size": f"{array.shape[1]}x{array.shape[0]}",
                     "min": float(finite.min()) if finite.size else float("nan"),
                     "max": float(finite.max()) if finite.size else float("nan"),
                     "mean": float(finite.mean()) if finite.size else float("nan"),
                     "nan": int(np.count_nonzero(np.isnan(values)))})
    return rows


def write_contact_sheet(folder: str | os.PathLike, sidecar: dict, out_png: str | os.PathLike) -> Path:
    """Write the labelled sheet of the scene in ``folder`` to ``out_png`` (atomically)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    scene, _ = read_exr(folder / SCENE_FILE)
    variants = sidecar["variants"]
    first_gamma = variants[0]["lens"]["gamma"] if variants else 2.2
    figure, axes = plt.subplots(1 + len(variants), 4, figsize=(12, 3 * (1 + len(variants))),
                                squeeze=False)
    for axis in axes.flat:
        axis.axis("off")
    _show(axes[0, 0], to_display(scene["aif_linear"].astype(np.float32), first_gamma),
          f"all-in-focus (display, gamma {first_gamma:.2f})")
    _show(axes[0, 1], scene["disparity"], "disparity (1 = near)", cmap="gray", limits=(0, 1))
    layer_ids = scene["layer_id"].astype(np.float32)
    _show(axes[0, 2], layer_ids, "layer id (0 = nearest)", cmap="tab20",
          limits=(0, max(float(layer_ids.max()), 1.0)))
    _show(axes[0, 3], scene["coverage"], "coverage of that layer", cmap="gray", limits=(0, 1))
    for row, variant in enumerate(variants, start=1):
        channels, _ = read_exr(folder / variant["file"])
        lens = variant["lens"]
        label = (f"v{row - 1}: K {lens['K']:.1f}, d_f {lens['focus_disparity']:.2f}, "
                 f"g {lens['gamma']:.1f}, blades {lens['aperture']['blades']}")
        _show(axes[row, 0], channels["bokeh"], f"{label}\nground truth (ray traced)")
        _show(axes[row, 1], channels["classical"], "classical (Alg. 2)")
        _show(axes[row, 2], channels["error_map"], "target error map (Alg. 1)", cmap="magma",
              limits=(0, 1))
        reach = max(lens["K"], 1e-6)
        _show(axes[row, 3], channels["defocus"], f"signed defocus (+-{reach:.1f} px)", cmap="RdBu_r",
              limits=(-reach, reach))
    figure.tight_layout()
    out_png = Path(out_png)
    with atomic_path(out_png) as tmp:
        figure.savefig(tmp, dpi=80, format="png")
    plt.close(figure)
    return out_png


def _show(axis, image, title, cmap=None, limits=None):
    image = np.asarray(image, dtype=np.float32)
    if image.ndim == 3:
        image = np.clip(image, 0.0, 1.0)  # viewing only: HDR display values above 1 saturate
        axis.imshow(image)
    else:
        low, high = limits
        axis.imshow(image, cmap=cmap, vmin=low, vmax=high)
    axis.set_title(title, fontsize=8)
