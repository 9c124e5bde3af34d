"""``datagen pack``: the packed copy gives the EXR path's items, is tied to the dataset's index, resumes, checks."""
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from conftest import MIXED_BLUR, build_dataset, items_under_one_seed  # noqa: E402
from datagen.cli import main  # noqa: E402
from datagen.dataset.index import open_index  # noqa: E402
from datagen.dataset.pack import PACK_DIR, PACK_NAME, index_digest, open_pack  # noqa: E402
from datagen.dataset.torch_loader import BokehTrainingSet  # noqa: E402
from datagen.errors import UserError  # noqa: E402

SIZE = 64


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    out = build_dataset(tmp_path_factory.mktemp("pack"), MIXED_BLUR, scenes=1, size=SIZE)
    assert main(["pack", str(out)]) == 0
    return out


@pytest.mark.parametrize("network", ["arnet", "iunet"])
@pytest.mark.parametrize("corruption", ["stored", "random"])
def test_packed_items_equal_the_exr_items(root, network, corruption):
    options = dict(crop=6, corrupt_probability=0.5, corruption=corruption)
    packed = BokehTrainingSet(root, network, source="packed", **options)
    exr = BokehTrainingSet(root, network, source="exr", **options)
    assert packed.items == exr.items and len(packed) >= 2
    for got, want in items_under_one_seed(packed, exr, range(3)):
        for a, b in zip(got, want):
            # float16 storage of colours and masks; defocus is stored as float32.
            torch.testing.assert_close(a, b, rtol=2e-3, atol=1e-3)
        torch.testing.assert_close(got[1], want[1], rtol=0, atol=1e-6)


def test_the_pack_index_is_tied_to_the_dataset_index(root):
    document = json.loads((root / PACK_DIR / PACK_NAME).read_text())
    index = open_index(root)
    assert document["index_sha256"] == index_digest(root)
    for sample in document["samples"]:
        listed = index.entry(sample["scene_index"])["files"]
        for name, sha in sample["sources"].items():
            assert listed[name]["sha256"] == sha
    assert document["counts"]["files"] == len(document["files"]) > 0


def test_check_finds_a_corrupt_packed_file(root, tmp_path, capsys):
    import shutil
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    assert main(["pack", str(copy), "--check"]) == 0
    victim = sorted((copy / PACK_DIR).rglob("image.npy"))[0]
    data = bytearray(victim.read_bytes())
    data[-1] ^= 0xFF
    victim.write_bytes(bytes(data))
    capsys.readouterr()
    assert main(["pack", str(copy), "--check"]) == 1
    assert "image.npy: corrupt" in capsys.readouterr().out


def test_a_grown_dataset_makes_the_pack_stale_and_a_rerun_packs_only_new_scenes(tmp_path):
    out = build_dataset(tmp_path / "grow", MIXED_BLUR, scenes=1, size=32)
    assert main(["pack", str(out)]) == 0
    build_dataset(out, MIXED_BLUR, scenes=2, size=32)  # resumes: adds scene 1, rewrites the index
    with pytest.raises(UserError, match="rerun datagen pack"):
        open_pack(out)
    with pytest.raises(UserError, match="rerun datagen pack"):
        BokehTrainingSet(out, "arnet", crop=2)
    from datagen.pipeline.pack import pack_dataset
    summary = pack_dataset(out)
    assert (summary.scenes, summary.packed) == (2, 1)
    assert len(BokehTrainingSet(out, "arnet", crop=2)) == 4


def test_packing_a_folder_that_is_no_dataset_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["pack", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("datagen: error:") and "\n" not in err
    assert not (tmp_path / PACK_DIR).exists()



def test_a_pack_of_another_resampling_is_refused(root):
    with pytest.raises(UserError, match="packed with resampling 'bilinear'"):
        BokehTrainingSet(root, "arnet", crop=8, resampling="area")
    assert len(BokehTrainingSet(root, "arnet", crop=8, resampling="area", source="exr")) >= 1


def test_packing_in_parallel_writes_the_same_copy(root, tmp_path):
    import shutil

    from datagen.pipeline.pack import pack_dataset
    copy = tmp_path / "copy"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns(PACK_DIR))
    build_dataset(copy, MIXED_BLUR, scenes=2, size=SIZE)  # one more scene, so two workers share the work
    pack_dataset(copy, workers=2)
    parallel = (copy / PACK_DIR / PACK_NAME).read_bytes()
    shutil.rmtree(copy / PACK_DIR)
    pack_dataset(copy, workers=1)
    assert (copy / PACK_DIR / PACK_NAME).read_bytes() == parallel
