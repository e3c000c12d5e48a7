"""Make ``docs/images/synth_frames.png``: synthetic frames beside their ground-truth depth.

    .venv/bin/python scripts/make_synth_figure.py [--out docs/images/synth_frames.png]

Renders four frames of a loop sequence with moving cars (seed 0, 416x128); moving cars are
outlined in the depth panels.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from scslam.io import write_with
from scslam.synth import SyntheticSequence


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "images" / "synth_frames.png"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    seq = SyntheticSequence("loop", 400, (416, 128), moving_objects=4, seed=args.seed)
    frames = [20, 110, 230, 330]
    fig, axes = plt.subplots(len(frames), 2, figsize=(10.4, 1.75 * len(frames)), dpi=100)
    for row, i in zip(axes, frames):
        f = seq.render(i)
        row[0].imshow(f.image)
        row[0].set_title(f"frame {i}", fontsize=8, loc="left")
        inv = np.where(f.depth > 0, 1.0 / np.maximum(f.depth, 1e-3), 0.0)
        shown = row[1].imshow(inv, cmap="magma", vmin=0, vmax=0.35)
        if f.moving.any():
            contours, _ = cv2.findContours(f.moving.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            for c in contours:
                c = c[:, 0]
                row[1].plot(np.append(c[:, 0], c[0, 0]), np.append(c[:, 1], c[0, 1]), color="cyan", lw=0.8)
        row[1].set_title("ground-truth depth (1/m); moving cars outlined", fontsize=8, loc="left")
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.colorbar(shown, ax=axes[:, 1], fraction=0.02, pad=0.01)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_with(out, lambda p: fig.savefig(p, bbox_inches="tight"))
    print(f"wrote {out} ({out.stat().st_size / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
