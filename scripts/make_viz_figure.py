"""Make the README's picture of the demo's Rerun recording (``docs/images/demo_rerun.png``).

    .venv/bin/scslam demo --out runs/demo --record runs/demo.rrd
    .venv/bin/python scripts/make_viz_figure.py --recording runs/demo.rrd --run runs/demo/run

It opens the recording in a headless Rerun viewer (``rerun.experimental.ViewerClient``, no window:
a GPU, or Mesa's software Vulkan driver lavapipe, ``apt-get install mesa-vulkan-drivers``), with
scslam's layout, the 3D view looking down on the optimised path from behind the start and the side
panels folded away, at the end of the timeline, and saves the viewer's screenshot, scaled to
``--width`` and reduced to 256 colours (the picture stays well under 300 KB). The viewer gets the
environment scslam gives every ``rerun`` process it starts (no usage data, see
``scslam.viz.stream``).

When no viewer can start (no graphics adapter), ``--fallback`` draws the same content with
matplotlib from the run folder instead (trajectories, loop edges, mesh vertices, the last frame and
its predicted depth), titled as a rendering and not a viewer screenshot.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from scslam.io import write_with
from scslam.trajectory import read_kitti_poses
from scslam.viz.stream import rerun_env, rerun_executable

ROOT = Path(__file__).resolve().parents[1]


def eye_for(run: Path) -> dict:
    """Eye of the 3D view: above and behind the optimised path's start, looking at its middle
    (KITTI axes: y down, so "up" is -y)."""
    pos = read_kitti_poses(run / "trajectory_opt.txt")[:, :3, 3]
    centre = (pos.min(axis=0) + pos.max(axis=0)) / 2
    span = float(np.linalg.norm(np.ptp(pos, axis=0)))
    return {"position": (centre + np.array([0.0, -0.75 * span, -0.55 * span])).tolist(),
            "look_target": centre.tolist(), "eye_up": [0.0, -1.0, 0.0]}


PORT = 9879


def picture_blueprint(blueprint: dict, eye: dict) -> dict:
    """The recording's layout (as ``ViewerClient.get_blueprint`` reads it) with the 3D view's eye
    set and the viewer's side and time panels folded away."""
    out = dict(blueprint)
    for path, entry in blueprint.items():
        if entry.get("ViewBlueprint", {}).get("class_identifier") == "3D":
            out[f"{path}/EyeControls3D"] = {"EyeControls3D": {k: list(map(float, v)) for k, v in eye.items()}}
    for panel in ("/blueprint_panel", "/selection_panel"):
        out[panel] = {"PanelBlueprint": {"state": "Hidden"}}
    out["/time_panel"] = {"TimePanelBlueprint": {**blueprint.get("/time_panel", {}).get("TimePanelBlueprint", {}),
                                                 "state": "Collapsed"}}
    return out


def screenshot(recording: Path, run: Path, settle_s: float) -> bytes:
    """PNG bytes of the headless viewer showing ``recording`` at its last frame."""
    os.environ.update(rerun_env())  # the viewer inherits it: no usage data
    from rerun.experimental import ViewerClient

    client = ViewerClient.spawn(headless=True, port=PORT, hide_welcome_screen=True, executable_path=rerun_executable())
    try:
        client.open(str(recording.resolve()))
        frames = next(t for t in client.get_state().recordings[0].timelines if t.name == "frame")
        client.set_time("frame", sequence=int(frames.end), play_state="paused")
        client.set_blueprint(picture_blueprint(client.get_blueprint(of="recording").blueprint, eye_for(run)),
                             of="recording")
        time.sleep(settle_s)  # the software rasteriser's first frames
        return client.take_screenshot()
    finally:
        client.quit()


def rendering(run: Path, weights: Path) -> bytes:
    """PNG bytes of the fallback: the recording's content drawn with matplotlib from the run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import open3d as o3d

    from frontend.inference import DepthPredictor
    from scslam.config import load_config
    from scslam.datasets import open_from_config
    from scslam.evaluation.alignment import fit_alignment

    f2f, opt = read_kitti_poses(run / "trajectory_f2f.txt"), read_kitti_poses(run / "trajectory_opt.txt")
    kfs = json.loads((run / "keyframes.json").read_text())["keyframes"]
    loops = json.loads((run / "loops.json").read_text())["loops"]
    kf_pos = {k["id"]: np.asarray(k["T_world_cam_opt"])[:3, 3] for k in kfs}
    fig = plt.figure(figsize=(12, 6), dpi=100)
    ax = fig.add_axes([0.03, 0.08, 0.55, 0.84])
    mesh = o3d.io.read_triangle_mesh(str(run / "mesh.ply"))
    v = np.asarray(mesh.vertices)
    if len(v):
        v = v[:: max(1, len(v) // 60000)]
        ax.scatter(v[:, 0], v[:, 2], s=0.2, c="0.75", lw=0, label="mesh vertices")
    if (run / "ground_truth.txt").is_file():
        gt = read_kitti_poses(run / "ground_truth.txt")
        g = fit_alignment(opt, gt, "7dof").apply(gt)[:, :3, 3]
        ax.plot(g[:, 0], g[:, 2], c="0.45", lw=1, label="ground truth (Sim(3)-aligned)")
    ax.plot(f2f[:, 0, 3], f2f[:, 2, 3], c="#e6a028", lw=1.2, label="frame-to-frame")
    ax.plot(opt[:, 0, 3], opt[:, 2, 3], c="#28aaff", lw=1.5, label="optimised")
    for rec in loops:
        a, b = kf_pos.get(rec["i"]), kf_pos.get(rec["j"])
        if a is not None and b is not None:
            ax.plot([a[0], b[0]], [a[2], b[2]], c="#28dc5a" if rec["used"] else "#eb3c3c", lw=0.8,
                    alpha=1.0 if rec["used"] else 0.4)
    ax.set_aspect("equal")
    ax.set_xlabel("x (network units)")
    ax.set_ylabel("z")
    ax.legend(loc="upper right", fontsize=8)
    seq = open_from_config(load_config([run / "config.yaml"]).data)
    image = seq[len(opt) - 1].image
    depth = DepthPredictor.from_weights(weights, bf16=False).predict([image], at_input_size=True)[0]
    for k, (title, data) in enumerate((("image (last frame)", image), ("predicted depth (turbo)", depth))):
        a = fig.add_axes([0.6, 0.55 - 0.45 * k, 0.38, 0.38])
        a.imshow(data, cmap="turbo" if k else None)
        a.set_title(title, fontsize=9)
        a.axis("off")
    fig.suptitle("A rendering of the demo recording's content with matplotlib (not a Rerun viewer screenshot)",
                 fontsize=11)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def shrink(png: bytes, width: int) -> bytes:
    """Scaled to ``width`` and reduced to 256 colours."""
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    img = img.resize((width, round(img.height * width / img.width)), Image.LANCZOS)
    out = io.BytesIO()
    img.quantize(256, method=Image.Quantize.MEDIANCUT).save(out, format="PNG", optimize=True)
    return out.getvalue()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recording", type=Path, required=True, help="the demo's .rrd (scslam demo --record)")
    p.add_argument("--run", type=Path, required=True, help="the demo's run folder (runs/demo/run)")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "images" / "demo_rerun.png")
    p.add_argument("--width", type=int, default=1200)
    p.add_argument("--settle", type=float, default=6.0, help="seconds the viewer draws before the screenshot")
    p.add_argument("--fallback", action="store_true", help="draw with matplotlib when the viewer cannot start")
    p.add_argument("--no-viewer", action="store_true", help="draw with matplotlib without trying the viewer")
    p.add_argument("--weights", type=Path, default=ROOT / "weights" / "scslam-synth-r18-224x64.pth")
    args = p.parse_args()
    try:
        if args.no_viewer:
            raise RuntimeError("--no-viewer")
        png, what = screenshot(args.recording, args.run, args.settle), "viewer screenshot"
    except Exception as exc:  # noqa: BLE001 - any failure of the viewer: say it, fall back if asked
        if not (args.fallback or args.no_viewer):
            sys.exit(f"make_viz_figure: the headless viewer failed ({type(exc).__name__}: {exc}); "
                     "--fallback draws a matplotlib rendering instead")
        png, what = rendering(args.run, args.weights), "matplotlib rendering"
    data = shrink(png, args.width)
    write_with(args.out, lambda tmp: Path(tmp).write_bytes(data))
    print(f"wrote {args.out} ({what}, {len(data) / 1e3:.0f} KB)")


if __name__ == "__main__":
    main()
