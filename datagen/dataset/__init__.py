"""The read side of a dataset: everything a consumer needs, nothing that builds.

``loader.BokehDataset`` reads samples by index and derives the multi-scale
targets (``targets``); ``torch_loader`` wraps it for PyTorch (``[torch]``
extra). ``layout`` says where files live, ``index`` reads the sharded index,
``integrity`` checks files against it, ``sheet`` draws contact sheets.
Nothing here imports ``datagen.pipeline``: the writer depends on the
reader's formats, never the other way round.
"""
from datagen.dataset.loader import SAMPLE_KEYS, BokehDataset

__all__ = ["BokehDataset", "SAMPLE_KEYS"]
