"""Make the README's pictures from a demo run and the shipped weights.

    .venv/bin/scslam demo --out runs/demo
    .venv/bin/python scripts/make_figures.py --demo runs/demo [--weights weights/scslam-synth-r18-224x64.pth]

Writes into ``docs/images/``:

- ``demo_top_view.png``: ground truth, frame-to-frame and optimised trajectories of the demo run,
  loop closures drawn (the run's ``trajectory_top_view.png``);
- ``demo_mesh.png``: the run's TSDF mesh, ray-cast from an oblique virtual camera;
- ``depth_maps.png``: frames of the demo loop (not seen in training), the shipped depth network's
  prediction and the rendered ground truth, as inverse depth with per-image median scaling.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

from backend.mapping import write_mesh_image  # noqa: E402
from frontend.inference import DepthPredictor  # noqa: E402
from scslam.app.demo import SEQUENCE, SHIPPED_WEIGHTS  # noqa: E402
from scslam.datasets import open_sequence  # noqa: E402
from scslam.io import write_with  # noqa: E402
from scslam.slam.frontends import read_depth_png  # noqa: E402


def depth_figure(data_root: Path, weights: Path, out: Path, frames: list[int]) -> None:
    seq = open_sequence("kitti_odometry", data_root, SEQUENCE, camera=2)
    pred = DepthPredictor.from_weights(weights, bf16=False)
    fig, axes = plt.subplots(len(frames), 3, figsize=(13.5, 1.6 * len(frames)), dpi=100)
    for row, i in zip(axes, frames):
        f = seq[i]
        d = pred.predict([f.image], at_input_size=True)[0]
        gt = read_depth_png(data_root / "sequences" / SEQUENCE / "depth_2" / f"{f.name}.png")
        valid = gt > 0
        d = d * np.median(gt[valid]) / np.median(d[valid])  # median scaling, as the depth metrics
        inv_p = 1.0 / np.maximum(d, 1e-3)
        inv_g = np.where(valid, 1.0 / np.maximum(gt, 1e-3), 0.0)
        vmax = float(np.percentile(inv_g[valid], 98))
        row[0].imshow(f.image)
        row[0].set_title(f"demo frame {i}", fontsize=8, loc="left")
        row[1].imshow(inv_p, cmap="magma", vmin=0, vmax=vmax)
        row[1].set_title("predicted (shipped DispResNet-18, median-scaled), 1/m", fontsize=8, loc="left")
        row[2].imshow(inv_g, cmap="magma", vmin=0, vmax=vmax)
        row[2].set_title("ground truth, 1/m", fontsize=8, loc="left")
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    write_with(out, lambda p: fig.savefig(p, bbox_inches="tight"))
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demo", required=True, type=Path, help="folder written by `scslam demo --out`")
    ap.add_argument("--weights", type=Path, default=SHIPPED_WEIGHTS)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    ap.add_argument("--frames", default="40,150,300,420", help="demo frames of the depth figure")
    args = ap.parse_args()
    run, data = args.demo / "run", args.demo / "data"
    for need in (run / "trajectory_top_view.png", run / "mesh.ply", data / "sequences" / SEQUENCE):
        if not need.exists():
            raise SystemExit(f"{need}: not found (run `scslam demo --out {args.demo}` first)")
    args.out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / "trajectory_top_view.png", args.out / "demo_top_view.png")
    write_mesh_image(run / "mesh.ply", args.out / "demo_mesh.png", size=(900, 600))
    depth_figure(data, args.weights, args.out / "depth_maps.png", [int(x) for x in args.frames.split(",")])
    for name in ("demo_top_view.png", "demo_mesh.png", "depth_maps.png"):
        p = args.out / name
        print(f"wrote {p} ({p.stat().st_size / 1024:.0f} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
