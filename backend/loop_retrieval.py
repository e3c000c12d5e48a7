"""Loop retrieval by votes of the keyframes' ORB features (``loops.descriptor: orb``).

A global descriptor sums a whole image into one vector: on the shared real footage the depth
encoder's pooled features put every kitchen frame within a cosine of 0.95-0.99 of every other, and
rank the HoloLens walk's return to its start (0.75 m, 45 degrees) 20th in the median. Local
features keep what a revisit under another viewpoint shares, a few hundred corners seen again.
So each keyframe's strongest :data:`VOTE_FEATURES` ORB descriptors (from the features the
verification extracts anyway, at the input's own size) go into a faiss binary index; a query's
descriptors each find their :data:`NEIGHBOURS` nearest stored ones within
:data:`MAX_DISTANCE` bits, and every keyframe those come from gets one vote from that
descriptor. Keyframes rank by their votes (``experiments/scripts/loop_retrieval.py`` measures
the ranking against the ground-truth revisits).

Only keyframes old enough to be candidates are in the index (the newest ``exclude_recent`` wait
outside it): they look most like the query and would otherwise take its nearest neighbours.

:func:`ratio_matches`, the verification's ratio-test matching of two keyframes' descriptors, is
the same exhaustive binary search in faiss.

The index is exact (``IndexBinaryFlat``) until it holds :data:`IVF_AFTER` descriptors, then an
inverted file (``IndexBinaryIVF``, :data:`IVF_LISTS` lists trained once on the descriptors held
then, :data:`IVF_PROBES` of them searched), so a query costs a sixteenth of the exact search
(random descriptors, 2 cores: 8-10 ms at 500 keyframes, 50-60 ms at 4,000). Memory: 32 bytes, an
8-byte id and a 4-byte owner per descriptor, 22 kB a keyframe (the features themselves spill to
disk as before).
"""

from __future__ import annotations

import numpy as np

from backend.errors import BackendError

#: strongest ORB descriptors (by detector response) of each keyframe in the index
VOTE_FEATURES = 500
#: nearest stored descriptors each query descriptor votes through
NEIGHBOURS = 10
#: largest Hamming distance (of 256 bits) of a neighbour that votes
MAX_DISTANCE = 64
#: descriptors in the index before it becomes an inverted file
IVF_AFTER = 20_000
#: the inverted file's lists, and how many of them a query searches
IVF_LISTS = 256
IVF_PROBES = 16


def strongest(descriptors: np.ndarray, response: np.ndarray | None, n: int = VOTE_FEATURES) -> np.ndarray:
    """The ``n`` descriptors with the highest detector response (all when there are fewer, or
    the first ``n`` without responses), as a C-contiguous ``(m, 32) uint8`` array."""
    d = np.asarray(descriptors, dtype=np.uint8).reshape(-1, 32)
    if response is not None and len(response) == len(d) and len(d) > n:
        d = d[np.argsort(-np.asarray(response), kind="stable")[:n]]
    return np.ascontiguousarray(d[:n])


class VoteIndex:
    """Keyframes' binary descriptors, queried by votes.

    ``add(descriptors)`` stores the next keyframe (positions 0, 1, ... in order of adding);
    ``votes(descriptors)`` gives one vote count per stored keyframe.
    """

    def __init__(self, neighbours: int = NEIGHBOURS, max_distance: int = MAX_DISTANCE,
                 ivf_after: int = IVF_AFTER, ivf_lists: int = IVF_LISTS, ivf_probes: int = IVF_PROBES) -> None:
        try:
            import faiss
        except ImportError as exc:  # a dependency of the package: only a broken install lacks it
            raise BackendError("loops.descriptor: orb needs faiss (pip install faiss-cpu)") from exc
        self._faiss = faiss
        self.neighbours, self.max_distance = int(neighbours), int(max_distance)
        self._ivf_after, self._lists, self._probes = int(ivf_after), int(ivf_lists), int(ivf_probes)
        self._index = faiss.IndexBinaryFlat(256)
        self._owner = np.zeros(4096, np.int32)  # keyframe position of each stored descriptor (grown by doubling)
        self.keyframes = 0
        self.inverted = False

    def __len__(self) -> int:
        return int(self._index.ntotal)

    def add(self, descriptors: np.ndarray) -> None:
        d = np.ascontiguousarray(np.asarray(descriptors, dtype=np.uint8).reshape(-1, 32))
        if len(d):
            n = len(self)
            if n + len(d) > len(self._owner):
                self._owner = np.resize(self._owner, max(2 * len(self._owner), n + len(d)))
            self._owner[n:n + len(d)] = self.keyframes
            self._index.add(d)
        self.keyframes += 1
        if not self.inverted and len(self) >= self._ivf_after:
            self._to_inverted_file()

    def _to_inverted_file(self) -> None:
        """Train an inverted file on every descriptor held and move them into it (in the same
        order, so the owners stay valid)."""
        faiss = self._faiss
        codes = faiss.rev_swig_ptr(self._index.xb.data(), len(self) * 32)
        codes = np.array(codes, dtype=np.uint8).reshape(-1, 32)
        ivf = faiss.IndexBinaryIVF(faiss.IndexBinaryFlat(256), 256, self._lists)  # keeps its quantizer alive
        ivf.cp.seed = 0
        ivf.train(codes)
        ivf.add(codes)
        ivf.nprobe = self._probes
        self._index, self.inverted = ivf, True

    def votes(self, descriptors: np.ndarray) -> np.ndarray:
        """``(keyframes,)`` float: per stored keyframe, how many query descriptors have it among
        their nearest neighbours (each descriptor votes at most once for a keyframe)."""
        out = np.zeros(self.keyframes)
        q = np.ascontiguousarray(np.asarray(descriptors, dtype=np.uint8).reshape(-1, 32))
        if not len(q) or not len(self):
            return out
        k = min(self.neighbours, len(self))
        dist, ids = self._index.search(q, k)
        rows, cols = np.nonzero((ids >= 0) & (dist <= self.max_distance))
        owners = self._owner[ids[rows, cols]]
        pairs = np.unique(rows * self.keyframes + owners)  # one vote per (descriptor, keyframe)
        np.add.at(out, pairs % self.keyframes, 1.0)
        return out


def ratio_matches(query: np.ndarray, train: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """The matches of the binary descriptors ``query`` (N, 32) uint8 to ``train`` (M, 32) that
    pass Lowe's ratio test (nearest Hamming distance below ``ratio`` times the second's), as
    ``(query indices, train indices)``.

    Exhaustive 2-nearest-neighbour search in faiss: the same matches as OpenCV's brute-force
    ``knnMatch`` (a match passes only if its distance is strictly below the second's, so how
    either breaks ties cannot change them; ``tests/backend/test_loop_closure.py`` pins it)
    at a quarter of the CPU time on 3,000 ORB features a frame.
    """
    import faiss  # a main dependency; imported here so that importing the back end stays light

    query = np.ascontiguousarray(query, dtype=np.uint8)
    train = np.ascontiguousarray(train, dtype=np.uint8)
    none = np.zeros(0, dtype=np.int64)
    if len(query) == 0 or len(train) < 2:
        return none, none
    index = faiss.IndexBinaryFlat(8 * train.shape[1])
    index.add(train)
    dist, nearest = index.search(query, 2)
    good = np.flatnonzero(dist[:, 0] < ratio * dist[:, 1])
    return good.astype(np.int64), nearest[good, 0].astype(np.int64)
