"""Peak RSS of each step of ``scslam run``, on bench_e2e's synthetic town, in one process per length.

    .venv/bin/python benchmarks/bench_stage_memory.py 500 4500     # after bench_e2e.py --scaling 500 4500 rendered it

Each step (the frame loop, the solve, the trajectory files, the map's TSDF integration and
submap closing, the mesh picture, the evaluation, the map score and its parts, the report) is
wrapped so that the kernel's peak-RSS counter (``VmHWM``) is read and reset (``clear_refs`` 5)
as it starts and ends: a step's figure is the highest RSS while it ran, nested steps counted in
their callers too. Printed per length: each step's peak and the RSS it started at, then the
growth of each peak from the first length to the last. Linux only; the sequence and weights are
those ``bench_e2e.py --scaling`` rendered into ``--data``.
"""

from __future__ import annotations

import argparse
import functools
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import bench_e2e as e2e

STACK: list[str] = []
PEAK: dict[str, float] = {}
ENTRY: dict[str, float] = {}


def _status(key: str) -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key):
                return int(line.split()[1]) / 1024
    return float("nan")


def _account() -> None:
    high = _status("VmHWM:")
    for label in STACK:
        PEAK[label] = max(PEAK.get(label, 0.0), high)
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")  # reset VmHWM to the current RSS


def _wrap(owner, name: str, label: str) -> None:
    fn = getattr(owner, name)

    @functools.wraps(fn)
    def inner(*args, **kwargs):
        _account()
        STACK.append(label)
        ENTRY.setdefault(label, _status("VmRSS:"))
        try:
            return fn(*args, **kwargs)
        finally:
            _account()
            STACK.pop()

    setattr(owner, name, inner)


def child(spec: dict) -> dict:
    import backend.mapping as backend_mapping
    import scslam.app.run as run
    import scslam.evaluation.map_score as map_score
    import scslam.evaluation.mesh as mesh
    import scslam.report as report
    import scslam.slam.api as api
    import scslam.slam.mapping as mapping
    from scslam.app.run import run_slam

    for owner, name, label in (
        (run, "_track", "frame loop and solve"), (api.Slam, "finish", "  solve"),
        (run, "_write_files", "trajectories, keyframes, loops"), (run, "_write_map", "map (mesh.ply, cloud.ply)"),
        (mapping.SubmapFusion, "integrate", "  TSDF integration"), (mapping.SubmapFusion, "_close", "  submap close"),
        (backend_mapping, "write_mesh_image", "mesh picture"), (report, "evaluate_run", "trajectory evaluation"),
        (run, "score_map", "map score"), (mesh, "read_mesh", "  read meshes"),
        (map_score, "score_synthetic_mesh", "  score"), (map_score, "visible_points", "    visibility"),
        (map_score, "point_to_surface_distance", "    precision distances"), (report, "write_run_report", "report"),
    ):
        _wrap(owner, name, label)
    cfg = e2e.run_config(spec)
    front = e2e.network_front_end(cfg, spec["weights"], tuple(spec["size"]))
    _account()
    PEAK.clear()
    with tempfile.TemporaryDirectory() as tmp:
        res = run_slam(cfg, Path(tmp) / "run", front_end=front)
    return {"frames": res.frames, "keyframes": res.keyframes, "failures": res.failures,
            "peaks": {k: round(v, 1) for k, v in PEAK.items()}, "entry": {k: round(v, 1) for k, v in ENTRY.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("frames", type=int, nargs="+", help="run lengths")
    parser.add_argument("--size", default="416x128", help="WIDTHxHEIGHT rendered by bench_e2e.py")
    parser.add_argument("--keyframe-every", type=int, default=3)
    parser.add_argument("--data", type=Path, default=e2e.REPO / "runs" / "bench_e2e")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return
    size = tuple(int(v) for v in args.size.lower().split("x"))
    root = args.data / f"{size[0]}x{size[1]}"
    if not (root / "bench.json").is_file():
        raise SystemExit(f"{root}: no rendered sequence; run bench_e2e.py --scaling {' '.join(map(str, args.frames))} first")
    weights = str(e2e.random_weights(args.data / "random_resnet18.pth"))
    results = {}
    for n in args.frames:
        spec = {"weights": weights, "keyframe_every": args.keyframe_every, "threads": None, "config_files": [],
                "root": str(root), "size": size, "frames": n, "overrides": []}
        proc = subprocess.run([sys.executable, __file__, "0", "--child", json.dumps(spec)], capture_output=True,
                              text=True, env=e2e.child_environment(), check=False)
        if proc.returncode != 0:
            raise SystemExit(f"run of {n} frames failed:\n{proc.stderr[-3000:]}")
        results[n] = json.loads(proc.stdout.strip().splitlines()[-1])
        r = results[n]
        print(f"\n{n} frames, {r['keyframes']} keyframes{'; FAILURES: ' + str(r['failures']) if r['failures'] else ''}")
        print(f"  {'step':34s} {'peak RSS':>9s} {'RSS at start':>13s}")
        for label, peak in r["peaks"].items():
            print(f"  {label:34s} {peak:5.0f} MiB {r['entry'].get(label, float('nan')):9.0f} MiB")
        print(f"  {'whole run (highest step)':34s} {max(r['peaks'].values()):5.0f} MiB", flush=True)
    lo, hi = min(results), max(results)
    if lo != hi:
        print(f"\ngrowth of each step's peak from {lo} to {hi} frames")
        for label, peak in results[hi]["peaks"].items():
            print(f"  {label:34s} {peak - results[lo]['peaks'].get(label, float('nan')):+6.0f} MiB")


if __name__ == "__main__":
    main()
