"""Place recognition over a map's keyframes: which saved views may a new frame be seeing?

Each keyframe of a :class:`~voxslam.relocalization.package.MapPackage` becomes a loop-closure
keyframe cloud (:func:`voxslam.loops.verification.make_node_cloud`, at ``map.voxel_size``)
with FPFH features on a 2x coarser copy (rotation invariant: a frame seen from another
heading still matches). A bag of words ranks the keyframes for a query:

1. **Vocabulary**: k-means (seeded, :data:`WORDS` words) over the features of all keyframes
   (at most :data:`VOCABULARY_SAMPLE` of them, drawn with the seed).
2. **Descriptor**: each cloud's histogram of words, weighted by inverse document frequency
   (words every keyframe has say little) and L2-normalised.
3. **Ranking**: cosine similarity of the query's descriptor with every keyframe's; the best
   :data:`CANDIDATES` go on to geometric registration (:mod:`.relocalize`).

Frames: keyframe clouds are in their own sensor frames; poses are the package's
``map_T_sensor``.
"""

from __future__ import annotations

import hashlib
import threading
import warnings
from collections import OrderedDict

import numpy as np
from scipy.cluster.vq import kmeans2
from scipy.spatial import cKDTree

from ..loops.verification import FPFH_RADIUS_FACTOR, NodeCloud, make_node_cloud
from .package import MapPackage

__all__ = ["PlaceIndex", "place_index", "clear_place_indexes", "WORDS", "CANDIDATES", "MAX_NODE_POINTS"]

WORDS = 64                  #: vocabulary size (k-means clusters of FPFH features)
VOCABULARY_SAMPLE = 20000   #: features the vocabulary is learnt from at most
CANDIDATES = 6              #: keyframes verified per relocalization attempt, best ranked first
MAX_NODE_POINTS = 6000      #: keyframe / query clouds are thinned to at most this many points (seeded)
KMEANS_ITERATIONS = 20
CACHED_INDEXES = 3          #: place_index keeps the indexes of this many packages (the most recently used)

_cache: "OrderedDict[tuple, PlaceIndex]" = OrderedDict()
_cache_lock = threading.Lock()


def _seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


class PlaceIndex:
    """Keyframe clouds, their FPFH features and bag-of-words descriptors (see the module
    docstring).

    Args:
        package: the map package.
        voxel_size: the clouds' voxel (m), ``map.voxel_size`` of the package.
        seed: seed of the clouds' thinning and of the vocabulary.

    Attributes:
        nodes: one :class:`~voxslam.loops.verification.NodeCloud` per keyframe (sensor frame).
        poses: (K, 4, 4) the keyframes' ``map_T_sensor``.
    """

    def __init__(self, package: MapPackage, voxel_size: float, seed: int = 0) -> None:
        self.voxel_size = float(voxel_size)
        self.seed = int(seed)
        self.poses = np.array(package.poses, dtype=np.float64)   # a copy: the index may outlive the package's arrays
        self.poses.setflags(write=False)
        self.nodes = [self.cloud(np.asarray(c, dtype=np.float64), int(f)) for c, f in
                      zip(package.clouds, package.frames)]
        features = [self._features(n) for n in self.nodes]
        stacked = np.concatenate([f for f in features if len(f)]) if any(len(f) for f in features) else np.zeros((0, 33))
        rng = np.random.default_rng(self.seed)
        if len(stacked) > VOCABULARY_SAMPLE:
            stacked = stacked[np.sort(rng.choice(len(stacked), VOCABULARY_SAMPLE, replace=False))]
        words = min(WORDS, max(len(stacked) // 4, 1))
        if len(stacked):
            with warnings.catch_warnings():  # "one of the clusters is empty": a word fewer, nothing for the user to do
                warnings.simplefilter("ignore", UserWarning)
                centroids, _ = kmeans2(stacked, words, iter=KMEANS_ITERATIONS, minit="++", seed=rng)
        else:
            centroids = np.zeros((1, 33))
        self._vocabulary = cKDTree(centroids)
        counts = np.array([self._histogram(f) for f in features]).reshape(len(features), len(centroids))
        document_frequency = np.count_nonzero(counts, axis=0)
        self._idf = np.log((len(features) + 1.0) / (document_frequency + 1.0))
        self._descriptors = np.array([self._normalised(h) for h in counts]).reshape(counts.shape)

    def __len__(self) -> int:
        return len(self.nodes)

    def cloud(self, points: np.ndarray, index: int = 0) -> NodeCloud:
        """A sensor-frame cloud (m) as a keyframe cloud: the loop closure's preprocessing at
        this index's voxel, thinned with a seed drawn from ``(seed, index)``."""
        return make_node_cloud(points, self.voxel_size, MAX_NODE_POINTS, seed=_seed(self.seed, index))

    def _features(self, node: NodeCloud) -> np.ndarray:
        if len(node) < 10:
            return np.zeros((0, 33))
        _, fpfh = node.features(self.voxel_size, FPFH_RADIUS_FACTOR * self.voxel_size)
        return np.asarray(fpfh.data).T

    def _histogram(self, features: np.ndarray) -> np.ndarray:
        hist = np.zeros(self._vocabulary.n)
        if len(features):
            _, words = self._vocabulary.query(features, k=1)
            hist += np.bincount(words, minlength=self._vocabulary.n)
        return hist

    def _normalised(self, hist: np.ndarray) -> np.ndarray:
        weighted = hist / max(hist.sum(), 1.0) * self._idf
        norm = np.linalg.norm(weighted)
        return weighted / norm if norm > 0 else weighted

    def rank(self, query: NodeCloud, limit: int = CANDIDATES) -> list[tuple[int, float]]:
        """The ``limit`` keyframes most similar to ``query`` (a :meth:`cloud`):
        ``(keyframe, cosine similarity)``, best first (ties: the lower keyframe)."""
        descriptor = self._normalised(self._histogram(self._features(query)))
        scores = self._descriptors @ descriptor
        order = np.lexsort((np.arange(len(scores)), -scores))[:int(limit)]
        return [(int(k), float(scores[k])) for k in order]


def _package_digest(package: MapPackage) -> str:
    """A digest of what a :class:`PlaceIndex` is built from: the keyframes' clouds, frame
    indices (their thinning seeds) and poses."""
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(package.frames, dtype=np.int64).tobytes())
    h.update(np.ascontiguousarray(package.poses, dtype=np.float64).tobytes())
    for cloud in package.clouds:
        cloud = np.ascontiguousarray(cloud)
        h.update(str((cloud.dtype.str, cloud.shape)).encode())
        h.update(cloud.tobytes())
    return h.hexdigest()


def place_index(package: MapPackage, voxel_size: float, seed: int = 0) -> PlaceIndex:
    """The :class:`PlaceIndex` of ``package``, built once per process for the same keyframes,
    voxel and seed (the :data:`CACHED_INDEXES` most recently used are kept). Building one
    costs seconds (7-10 s for the 191 keyframes of the built-in sequence's map on 2 cores:
    a keyframe cloud, normals and FPFH features each, then the vocabulary), and a notebook or
    a test localizes in the same map many times; the index is read-only once built, so every
    localizer in the map can share it (the same object, the same results). An index holds its
    keyframes' clouds, normals and features, about 1 MB a keyframe: :func:`clear_place_indexes`
    frees them."""
    key = (_package_digest(package), float(voxel_size), int(seed),
           WORDS, VOCABULARY_SAMPLE, MAX_NODE_POINTS, KMEANS_ITERATIONS)   # the settings, should one be changed
    with _cache_lock:   # one build per key, also from threads
        index = _cache.pop(key, None)
        if index is None:
            index = PlaceIndex(package, voxel_size, seed=seed)
        _cache[key] = index
        while len(_cache) > CACHED_INDEXES:
            _cache.popitem(last=False)
    return index


def clear_place_indexes() -> None:
    """Forget the place indexes :func:`place_index` keeps (their memory goes with the last
    localizer that holds one)."""
    with _cache_lock:
        _cache.clear()

