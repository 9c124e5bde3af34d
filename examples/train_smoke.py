"""Train a small ARNet-like and IUNet-like pair on a bokeh-datagen dataset: the starting point.

This is the shape of a BokehMe training loop (Peng et al., CVPR 2022,
Sec. 3.3), in miniature: two networks of a few convolutions each, written
here, fed by ``datagen.dataset.torch_loader.BokehTrainingSet``.

* ARNet-like: image (3) + signed defocus (1, in units of 10 px) at ARNet's
  scale 1/s, space-to-depth by 2, plus a gamma plane -> bokeh (3) and an
  error-map logit (1), back to full size by depth-to-space. Loss: L1 on the
  bokeh plus binary cross-entropy of the error map (Alg. 1's target).
* IUNet-like: image, defocus clamped to [-1, 1], the coarser level's bokeh
  (upsampled to the step's level by the loader, as demo.py upsamples it) and
  a gamma plane -> bokeh. Loss: L1.

Both train on the ``train`` split and are scored before and after on a fixed
set of ``validation`` items (the split is by scene index), so the printed
drop is on scenes the networks never saw. Inputs are corrupted on the fly
(``corruption="random"``) with probability --corrupt.

Usage (a 16-scene dataset builds in a minute or two on a laptop)::

    datagen build --scenes 16 --out /tmp/smoke --set scene.size=128 \\
        --set scene.n_foregrounds=8 --set render.quality=0.05
    datagen pack /tmp/smoke            # optional: the loader then reads the packed copy
    python examples/train_smoke.py /tmp/smoke --steps 300

A real run swaps in BokehMe's ARNet and IUNet, larger crops (256) and many
more steps; the loader, the tuple layout and the split stay as they are.
"""
from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F
from torch import nn

from datagen.dataset.torch_loader import BokehTrainingSet


def _convs(channels_in: int, width: int, channels_out: int, depth: int) -> nn.Sequential:
    layers, channels = [], channels_in
    for _ in range(depth - 1):
        layers += [nn.Conv2d(channels, width, 3, padding=1), nn.LeakyReLU(0.1)]
        channels = width
    return nn.Sequential(*layers, nn.Conv2d(channels, channels_out, 3, padding=1))


class TinyARNet(nn.Module):
    """image + defocus, space-to-depth by 2, gamma plane -> bokeh + error-map logit."""

    def __init__(self, width: int = 32, depth: int = 4):
        super().__init__()
        self.body = _convs(4 * 4 + 1, width, 4 * 4, depth)

    def forward(self, image, defocus, gamma):
        x = F.pixel_unshuffle(torch.cat([image, defocus], 1), 2)
        x = torch.cat([x, gamma.expand(-1, 1, *x.shape[2:])], 1)  # gamma [B,1,1,1] broadcasts to a plane
        y = F.pixel_shuffle(self.body(x), 2)
        return y[:, :3], y[:, 3:]


class TinyIUNet(nn.Module):
    """image, clamped defocus, coarser bokeh (upsampled to this level), gamma plane -> bokeh."""

    def __init__(self, width: int = 32, depth: int = 4):
        super().__init__()
        self.body = _convs(3 + 1 + 3 + 1, width, 3, depth)

    def forward(self, image, defocus, coarse, gamma):
        return self.body(torch.cat([image, defocus, coarse, gamma.expand(-1, 1, *image.shape[2:])], 1))


def arnet_loss(model, batch):
    image, defocus, gamma, bokeh, error_map = batch
    predicted, logit = model(image, defocus, gamma)
    return F.l1_loss(predicted, bokeh) + 0.1 * F.binary_cross_entropy_with_logits(logit, error_map)


def iunet_loss(model, batch):
    image, defocus, coarse, gamma, bokeh, _fusion_mask = batch
    return F.l1_loss(model(image, defocus, coarse, gamma), bokeh)


def _forever(loader):
    if len(loader) == 0:
        raise ValueError("the training split has no items; build more scenes or use a smaller crop")
    while True:
        yield from loader


def train(root, steps: int = 300, crop: int = 48, batch_size: int = 8, workers: int = 0,
          validation_every: int = 8, corrupt_probability: float = 0.5, learning_rate: float = 2e-3,
          seed: int = 0, log=print) -> dict:
    """Train both networks for ``steps`` steps each; return their validation losses before/after."""
    results = {}
    for network, model, loss_of in (("arnet", TinyARNet(), arnet_loss), ("iunet", TinyIUNet(), iunet_loss)):
        torch.manual_seed(seed)
        options = dict(network=network, crop=crop, validation_every=validation_every)
        train_set = BokehTrainingSet(root, split="train", corrupt_probability=corrupt_probability, **options)
        validation_set = BokehTrainingSet(root, split="validation", **options)
        torch.manual_seed(seed + 1)  # a fixed set of validation crops, scored before and after
        fixed = list(torch.utils.data.DataLoader(validation_set, batch_size=batch_size))

        def validation_loss():
            model.eval()
            with torch.no_grad():
                total = sum(loss_of(model, batch).item() * len(batch[0]) for batch in fixed)
            model.train()
            return total / len(validation_set)

        loader = torch.utils.data.DataLoader(train_set, batch_size=batch_size, shuffle=True,
                                             num_workers=workers, persistent_workers=workers > 0)
        optimiser = torch.optim.Adam(model.parameters(), lr=learning_rate)
        before = validation_loss()
        started = time.perf_counter()
        for step, batch in zip(range(1, steps + 1), _forever(loader)):
            loss = loss_of(model, batch)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            if step % max(steps // 5, 1) == 0:
                log(f"{network} step {step}: train loss {loss.item():.4f}")
        after = validation_loss()
        log(f"{network}: {len(train_set)} train / {len(validation_set)} validation items "
            f"({train_set.dropped} levels too small for crop {crop} left out); validation loss "
            f"{before:.4f} -> {after:.4f} in {steps} steps, {time.perf_counter() - started:.1f} s")
        results[network] = {"before": before, "after": after}
    return results


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", help="a dataset built by datagen build (packed or not)")
    parser.add_argument("--steps", type=int, default=300, help="optimiser steps per network (default 300)")
    parser.add_argument("--crop", type=int, default=48, help="crop size in px, even (default 48)")
    parser.add_argument("--batch", type=int, default=8, help="batch size (default 8)")
    parser.add_argument("--workers", type=int, default=2, help="DataLoader worker processes (default 2)")
    parser.add_argument("--validation-every", type=int, default=8,
                        help="1 scene in N validates (scene index %% N == N - 1; default 8)")
    parser.add_argument("--corrupt", type=float, default=0.5,
                        help="probability of an on-the-fly disparity corruption per item (default 0.5)")
    args = parser.parse_args(argv)
    train(args.dataset, args.steps, args.crop, args.batch, args.workers, args.validation_every, args.corrupt)


if __name__ == "__main__":
    main()
