"""DrQ's random shift: the index-clamping crop of `tacex_dsrl.drq.random_shift` against pad-then-gather.

Baseline: replicate-pad a float copy with ``F.pad`` and gather every sample's
crop with advanced indexing, then round back to uint8 (the implementation
before this one; DrQ's reference pads the same way). Both are timed side by
side on the same batch and offsets, and their outputs are compared. The shift
runs twice per DrQ update (s and s').

Usage: python benchmarks/drq_shift.py [--batch-size 128] [--size 64] [--iters 50]
"""

from __future__ import annotations

import argparse
import time

import torch
from torch.nn import functional as F

from tacex_dsrl.drq import random_shift


def pad_then_gather(images: torch.Tensor, pad: int = 4, generator: torch.Generator | None = None) -> torch.Tensor:
    """The baseline: float replicate-pad, per-sample crop by advanced indexing, round to uint8."""
    b, h, w, _ = images.shape
    x = F.pad(images.permute(0, 3, 1, 2).float(), (pad,) * 4, mode="replicate")
    dx = torch.randint(0, 2 * pad + 1, (b,), generator=generator)
    dy = torch.randint(0, 2 * pad + 1, (b,), generator=generator)
    rows = dy[:, None] + torch.arange(h)[None]
    cols = dx[:, None] + torch.arange(w)[None]
    batch = torch.arange(b)[:, None, None]
    return x.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]].round().to(images.dtype)


def ms_per_call(fn, images: torch.Tensor, iters: int) -> float:
    fn(images)
    start = time.perf_counter()
    for _ in range(iters):
        fn(images)
    return (time.perf_counter() - start) / iters * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--iters", type=int, default=50)
    args = parser.parse_args()
    torch.set_num_threads(1)
    images = torch.randint(0, 256, (args.batch_size, args.size, args.size, 3), dtype=torch.uint8)
    same = torch.equal(
        random_shift(images, generator=torch.Generator().manual_seed(0)),
        pad_then_gather(images, generator=torch.Generator().manual_seed(0)),
    )
    ours, base = ms_per_call(random_shift, images, args.iters), ms_per_call(pad_then_gather, images, args.iters)
    print(f"batch {args.batch_size} x {args.size}x{args.size}x3 uint8, 1 thread, {args.iters} calls each")
    print(f"pad-then-gather (baseline): {base:.2f} ms per call")
    print(f"index-clamping crop (ours): {ours:.2f} ms per call")
    print(f"speed-up: {base / ours:.1f}x; outputs equal for equal offsets: {same}")


if __name__ == "__main__":
    main()
