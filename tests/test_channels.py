"""The channel table: docs/dataset-format.md agrees with it, and the writer and loader go through it."""
from pathlib import Path

import numpy as np
import pytest

from datagen.dataset import SAMPLE_KEYS
from datagen.dataset import channels as ch

DOC = Path(__file__).resolve().parents[1] / "docs" / "dataset-format.md"


def doc_table(heading: str) -> dict[str, list[str]]:
    """Rows of the first table under ``heading`` in the format doc: first cell (no backticks) -> cells."""
    text = DOC.read_text(encoding="utf-8")
    section = text[text.index(heading):]
    rows = {}
    for line in section.splitlines()[1:]:
        if line.startswith("## "):
            break
        if line.startswith("| `"):
            cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
            rows[cells[0].strip("`")] = cells[1:]
        elif rows and not line.startswith("|"):
            break  # the table ended
    return rows


def documented_name(channel: ch.Channel) -> str:
    name = channel.name + ("_NN" if channel.numbered else "")
    return name + (".R/G/B" if channel.components == 3 else "")


@pytest.mark.parametrize("scope, heading", [("scene", "## `scene.exr` (per scene)"),
                                            ("variant", "## `variant_NN.exr` (per variant)")])
def test_every_channel_is_documented_with_its_type_space_and_units(scope, heading):
    rows = doc_table(heading)
    table = [c for c in ch.CHANNELS if c.scope == scope]
    assert sorted(rows) == sorted(documented_name(c) for c in table)  # none missing, none stale
    for channel in table:
        pixel_type, space, units = rows[documented_name(channel)][:3]
        assert (pixel_type, space, units) == (channel.pixel_type, channel.space, channel.units), channel.name


def test_every_header_attribute_is_documented():
    rows = doc_table("## Header attributes")
    assert sorted(rows) == sorted(a.name for a in ch.ATTRIBUTES)
    for attribute in ch.ATTRIBUTES:
        kind, units, scope = rows[attribute.name][:3]
        assert (kind, units, scope) == (attribute.kind, attribute.units, attribute.scope), attribute.name


def test_the_loader_keys_are_the_table_names():
    names = [c.name for c in ch.CHANNELS]
    assert [key for key in SAMPLE_KEYS if key in names] == names
    assert len(set(SAMPLE_KEYS)) == len(SAMPLE_KEYS)


def test_writer_names_and_dtypes_come_from_the_table():
    image = np.full((4, 5, 3), 0.5, np.float64)  # any float: encode casts to the table's type
    arrays = {c: (image if c.components == 3 else image[..., 0]) for c in ch.VARIANT_CHANNELS}
    stored = ch.encode("variant", arrays)
    assert list(stored) == [c.name for c in ch.VARIANT_CHANNELS]
    assert all(stored[c.name].dtype == c.dtype for c in ch.VARIANT_CHANNELS)
    scene = {c: image[..., 0] for c in ch.SCENE_CHANNELS}
    scene[ch.AIF_LINEAR] = image
    scene[ch.DISPARITY_CORRUPTED] = [image[..., 0]] * 2
    assert [n for n in ch.encode("scene", scene) if "corrupted" in n] == [
        "disparity_corrupted_00", "disparity_corrupted_01"]
    assert ch.decode(ch.DISPARITY_CORRUPTED, ch.encode("scene", scene)).shape == (2, 4, 5)
    scene[ch.DISPARITY_CORRUPTED] = []
    assert ch.decode(ch.DISPARITY_CORRUPTED, ch.encode("scene", scene)).shape == (0, 4, 5)


@pytest.mark.parametrize("change, match", [
    (lambda a: a.pop(ch.BOKEH), "missing"),
    (lambda a: a.update({ch.DISPARITY: a[ch.DEFOCUS]}), "not of this scope"),
    (lambda a: a.update({ch.IMAGE: a[ch.DEFOCUS]}), "component"),
    (lambda a: a.update({ch.BOKEH: np.full((4, 5, 3), 1e6)}), "65504"),
    (lambda a: a.update({ch.BOKEH_NOISE: np.full((4, 5), -np.inf, np.float16)}), "65504"),
])
def test_encode_refuses_a_stack_that_does_not_match_the_table(change, match):
    arrays = {c: np.zeros((4, 5, 3) if c.components == 3 else (4, 5)) for c in ch.VARIANT_CHANNELS}
    change(arrays)
    with pytest.raises(ValueError, match=match):
        ch.encode("variant", arrays)

