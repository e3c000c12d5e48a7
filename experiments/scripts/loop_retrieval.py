"""Which retrieval ranks the real revisits of the shared sequences (issue 35)?

For every ``--step``-th frame of a real sequence (7-Scenes kitchen 0-499, the HoloLens walk, or
either played forwards then backwards), the true revisits are the earlier frames at least
``--gap`` frames back whose ground-truth camera lies within ``--radius`` metres and ``--angle``
degrees. Each retrieval method ranks those earlier frames for every query that has a true
revisit; printed: recall at 1 and at 5 (the share of such queries with a true revisit among the
top 1 / 5) and the median rank of the best true revisit.

Methods:
- ``thumbnail``: the grey 16x12 thumbnail's cosine (``loops.descriptor: thumbnail``);
- ``encoder``: the depth encoder's pooled deepest features (``loops.descriptor: encoder``, the
  shipped weights at their training size);
- ``encoder_centred``: the same features less their running mean over every frame up to the
  query (the part all frames of one scene share), then unit length again;
- ``orb_pair``: the number of ORB matches passing Lowe's ratio test between the query and each
  frame (3000 ORB features at the input's own size, as verification matches them): exhaustive,
  the reference for what matching can rank;
- ``orb_vote``: every query feature's ``--k`` nearest database features (Hamming distance under
  ``--max-distance``) vote once for each frame they come from; ``--vote-features`` strongest
  features per frame (what an index of all keyframes' features would hold).

    .venv/bin/python experiments/scripts/loop_retrieval.py --sequence kitchen --step 5
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from backend.loop_retrieval import strongest  # noqa: E402

SHARED = REPO.parent / "shared" / "data"


def load(sequence: str, step: int, played_back: bool):
    if sequence == "kitchen":
        root = SHARED / "7scenes_redkitchen"
        names = [root / f"frame-{i:06d}.color.jpg" for i in range(500)]
        poses = [np.loadtxt(root / f"frame-{i:06d}.pose.txt") for i in range(500)]
    elif sequence == "hololens":
        root = SHARED / "hololens"
        names = sorted((root / "images").glob("*.png"))
        poses = [row.reshape(4, 4) for row in np.loadtxt(root / "poses.txt")]
    else:
        raise SystemExit(f"--sequence: expected kitchen or hololens, got {sequence}")
    order = list(range(0, len(names), step))
    if played_back:
        order = order + order[::-1][1:]
    images = {}
    for i in sorted(set(order)):
        images[i] = cv2.cvtColor(cv2.imread(str(names[i])), cv2.COLOR_BGR2RGB)
    return order, images, np.stack(poses)


def revisits(order, poses, gap, radius, angle):
    """query position q -> set of database positions p < q - gap (in ``order``) that are true revisits."""
    from scslam.evaluation.loops import revisit_pairs

    truth = {}
    for q in range(len(order)):
        earlier = np.arange(0, max(0, q - gap))
        hit = revisit_pairs(poses, [order[p] for p in earlier], [order[q]] * len(earlier), radius, angle)
        if hit.any():
            truth[q] = set(earlier[hit].tolist())
    return truth


def thumbnails(order, images):
    from backend.loop_closure import thumbnail_descriptor

    return np.stack([thumbnail_descriptor(images[i]) for i in order])


def encoder(order, images):
    from scslam.slam.frontends import NetworkFrontEnd

    fe = NetworkFrontEnd.from_weights(REPO / "weights" / "scslam-synth-r18-224x64.pth", descriptors=True)
    out = []
    for n in range(0, len(order), 8):
        batch = np.stack([images[i] for i in order[n:n + 8]])
        _, d = fe.depth.predict_with_descriptors(batch)
        out.append(d)
    d = np.concatenate(out).astype(np.float32)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def orb(order, images, n):
    det = cv2.ORB_create(nfeatures=n)
    feats = {}
    for i in set(order):
        grey = cv2.cvtColor(images[i], cv2.COLOR_RGB2GRAY)
        kp, des = det.detectAndCompute(grey, None)
        resp = np.array([k.response for k in kp])
        feats[i] = (des, resp)
    return feats


def rank_of(scores, candidates, truth):
    ranked = [candidates[k] for k in np.argsort(-np.asarray(scores), kind="stable")]
    return min(ranked.index(p) for p in truth)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequence", default="kitchen")
    ap.add_argument("--step", type=int, default=5)
    ap.add_argument("--played-back", action="store_true")
    ap.add_argument("--gap", type=int, default=20, help="least separation in queries (positions in the order)")
    ap.add_argument("--radius", type=float, default=0.3)
    ap.add_argument("--angle", type=float, default=30.0)
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--max-distance", type=int, default=64)
    ap.add_argument("--vote-features", type=int, default=1000)
    ap.add_argument("--methods", nargs="+", default=["thumbnail", "encoder", "encoder_centred", "orb_pair", "orb_vote"])
    args = ap.parse_args()
    order, images, poses = load(args.sequence, args.step, args.played_back)
    truth = revisits(order, poses, args.gap, args.radius, args.angle)
    print(f"{args.sequence}{' played back' if args.played_back else ''}: {len(order)} frames, "
          f"{len(truth)} queries with a true revisit ({args.radius} m, {args.angle} deg, gap {args.gap})")
    queries = sorted(truth)
    feats = orb(order, images, 3000) if any(m.startswith("orb") for m in args.methods) else None
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    for method in args.methods:
        t0 = time.perf_counter()
        ranks, examples = [], []
        if method in ("thumbnail", "encoder", "encoder_centred"):
            D = thumbnails(order, images) if method == "thumbnail" else encoder(order, images)
        for q in queries:
            cands = list(range(0, q - args.gap))
            if method in ("thumbnail", "encoder"):
                scores = D[cands] @ D[q]
            elif method == "encoder_centred":
                C = D[:q + 1] - D[:q + 1].mean(axis=0)
                C /= np.linalg.norm(C, axis=1, keepdims=True)
                scores = C[cands] @ C[q]
            elif method == "orb_pair":
                dq = feats[order[q]][0]
                scores = []
                for p in cands:
                    m = matcher.knnMatch(dq, feats[order[p]][0], k=2)
                    scores.append(sum(1 for x in m if len(x) == 2 and x[0].distance < 0.8 * x[1].distance))
            else:  # orb_vote
                dbs, owner = [], []
                for p in cands:
                    dbs.append(strongest(*feats[order[p]], args.vote_features))
                    owner.append(np.full(len(dbs[-1]), p))
                db, owner = np.concatenate(dbs), np.concatenate(owner)
                dq = strongest(*feats[order[q]], args.vote_features)
                m = matcher.knnMatch(dq, db, k=args.k)
                votes = np.zeros(len(cands))
                for row in m:
                    hit = {owner[x.trainIdx] for x in row if x.distance <= args.max_distance}
                    for p in hit:
                        votes[p] += 1
                scores = votes
            r = rank_of(scores, cands, truth[q])
            ranks.append(r)
            if len(examples) < 400:
                best = cands[int(np.argmax(scores))]
                examples.append((order[q], order[best], best in truth[q]))
        ranks = np.array(ranks)
        print(f"  {method:10s} recall@1 {np.mean(ranks < 1):.2f}  @5 {np.mean(ranks < 5):.2f}  "
              f"median rank {np.median(ranks):.0f}  ({time.perf_counter() - t0:.0f} s)")
        late = [(f, b, ok) for f, b, ok in examples if f >= 470]
        if late:
            print("    late queries (frame -> top frame, true?):", " ".join(f"{f}->{b}{'+' if ok else '-'}"
                                                                       for f, b, ok in late[:12]))


if __name__ == "__main__":
    main()
