"""Loop closure around any localizer: keyframe pose graph, loop verification, correction.

:class:`LoopClosingLocalizer` wraps a base localizer (thesis or improved odometry) and
leaves it untouched: ``step`` delegates to it, then

1. **keyframes (graph nodes)**: the first usable frame, then every frame whose odometry
   pose moved more than ``node_distance`` or rotated more than ``node_angle_deg`` from the
   last node's. The graph keeps its own keyframes, independent of the odometry's (which
   serve its map and tracking); this keeps the graph's density, and so the cost of the
   loop search and of the optimiser, fixed per metre of path. A node stores its frame's
   cloud downsampled at ``voxel_size`` (0 = the map's voxel size) and thinned to at most
   ``max_points`` points, in the sensor frame;
   consecutive nodes are joined by an odometry edge (their odometry relative pose, with
   the information matrix of their two clouds);
2. **loops**: each new node looks for candidates (:mod:`.detection`), ranks the nearest
   :data:`CANDIDATE_POOL` x ``max_candidates`` of them by predicted overlap, verifies at
   most ``max_candidates`` of them (:mod:`.verification`) and, on the first accepted one,
   adds a loop edge (uncertain, prunable);
3. **optimisation**: with ``optimize = "online"`` the graph is optimised every time a loop
   is accepted, so later candidates are searched around corrected poses and the returned
   poses are corrected from then on (the base localizer keeps tracking in its own frame;
   each returned pose is ``corrected_node @ inv(odometry_node) @ odometry_frame``). With
   ``"end"`` the returned per-frame poses are the base's and the graph is optimised once,
   in :meth:`finish`. Both end with a final optimisation in :meth:`finish`;
4. **correction** (:meth:`finish`): every frame's pose follows its keyframe
   (:func:`.correction.propagate_corrections`) and the voxel map is rebuilt from the
   odometry's map updates at the corrected poses (:func:`.correction.rebuild_map`).

:meth:`finish` returns the dictionary the pipeline copies into ``Result.extras``:
``poses`` / ``map`` (replace the trajectory and map), ``poses_before_loops``,
``map_before_loops``, ``loops`` (one record per verified candidate), ``loops_accepted``,
``loops_rejected`` (verified and rejected, or pruned by the optimiser),
``loop_candidates_gated`` (candidates dropped by the predicted-overlap gate),
``loop_nodes`` (frame positions of the keyframes), ``loop_graph`` (node poses
before/after and the edges), ``loop_closure_time_s`` (wall seconds this wrapper spent,
included in the run's wall time; the base localizer's share is the rest) and
``loop_closure_cpu_s`` (the process CPU seconds of the same intervals).

Assumption on the base: a ``StepResult.map_update`` holds the frame's cloud placed at that
step's returned pose (true of every localizer here).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..core import se3
from ..core.config import Config
from ..core.frame import Frame
from ..localization.base import StepResult
from ..localization.registration import pose_distance
from ..mapping.voxelmap import VoxelMap
from .correction import propagate_corrections, rebuild_map
from .detection import drift_allowance, loop_candidates, rank_candidates
from .graph import PoseGraph, information_matrix
from .verification import LoopCheck, NodeCloud, make_node_cloud, verify_loop

__all__ = ["LoopClosingLocalizer", "LOOP_STAGES", "MIN_NODE_POINTS"]

#: Timing keys this wrapper adds to ``StepResult.timings`` (s).
LOOP_STAGES = ("loop_node", "loop_verify", "loop_optimize")

#: A frame with fewer points than this after downsampling does not become a graph node.
MIN_NODE_POINTS = 50

#: The nearest ``CANDIDATE_POOL x max_candidates`` candidates are ranked by predicted overlap
#: (bounds the per-keyframe search cost on long sequences that revisit a place many times).
CANDIDATE_POOL = 5


@dataclasses.dataclass
class _Node:
    pos: int              # position of its frame in the run (0-based)
    index: int            # the frame's index
    path: float           # odometry path length travelled up to it (m)
    cloud: NodeCloud


class LoopClosingLocalizer:
    """Adds keyframe loop closure and pose-graph optimisation to ``base``.

    Args:
        base: a localizer with ``step(frame) -> StepResult`` (and optionally ``map`` and
            ``finish()``).
        config: the configuration; ``config.loop_closure`` holds the settings.

    Attributes:
        graph: the :class:`~voxslam.loops.graph.PoseGraph` (node poses are the current,
            possibly corrected, estimates).
        loops: loop records so far (see :meth:`finish`).
    """

    def __init__(self, base, config: Config | None = None):
        self.base = base
        self.config = config or Config()
        self.cfg = self.config.loop_closure
        self.voxel = float(self.cfg.voxel_size or self.config.map.voxel_size)
        self.graph = PoseGraph()
        self.loops: list[dict] = []
        self._nodes: list[_Node] = []
        self._odometry: list[np.ndarray] = []        # base pose per frame position
        self._frame_node: list[int] = []             # node each frame position is attached to
        self._indices: list[int] = []
        self._updates: list[tuple[int, np.ndarray]] = []
        self._travel = 0.0
        self._time = 0.0
        self._cpu = 0.0
        self._own_map = None
        if getattr(base, "map", None) is None:  # keep the odometry's map here (the pipeline would)

            self._own_map = VoxelMap.from_config(self.config.map)
        self._candidates_seen = 0                   # candidates dropped by the overlap gate

    # ----------------------------------------------------------------- delegation
    @property
    def map(self):
        """The odometry's map (before loop correction): the base localizer's own map, or one
        this wrapper fills with the base's map updates when the base has none."""
        base_map = getattr(self.base, "map", None)
        return base_map if base_map is not None else self._own_map

    def __getattr__(self, name):  # keyframes, details, ... of the base
        if name == "base":
            raise AttributeError(name)
        return getattr(self.base, name)

    # --------------------------------------------------------------------- step
    def step(self, frame: Frame) -> StepResult:
        """Delegate to the base, then update the graph (see the module docstring)."""
        res = self.base.step(frame)
        if self._own_map is not None and res.map_update is not None:
            t_map = time.perf_counter()
            self._own_map.insert(res.map_update.points_world, res.map_update.origin)
            res.timings["map_insert"] = res.timings.get("map_insert", 0.0) + time.perf_counter() - t_map
        t0, c0 = time.perf_counter(), time.process_time()
        timings = {k: 0.0 for k in LOOP_STAGES}
        pos = len(self._odometry)
        odo = np.asarray(res.pose, dtype=np.float64).copy()
        if self._odometry:
            self._travel += float(np.linalg.norm(odo[:3, 3] - self._odometry[-1][:3, 3]))
        self._odometry.append(odo)
        self._indices.append(int(frame.index))
        if res.map_update is not None:
            pts = np.asarray(res.map_update.points_world, dtype=np.float64)
            self._updates.append((pos, se3.transform_points(se3.inverse(odo), pts)))
        if not res.flagged and self._wants_node(odo):
            t1 = time.perf_counter()
            seed = int(np.random.SeedSequence([self.config.seed, frame.index]).generate_state(1)[0])
            cloud = make_node_cloud(frame.points, self.config.preprocess, self.voxel, self.cfg.max_points, seed=seed)
            timings["loop_node"] = time.perf_counter() - t1
            if len(cloud) >= MIN_NODE_POINTS:
                self._add_node(pos, int(frame.index), odo, cloud, timings)
        self._frame_node.append(len(self._nodes) - 1 if self._nodes else -1)
        out = res
        if self.cfg.optimize == "online" and self._nodes and self.graph.loop_edges:
            out = dataclasses.replace(res, pose=self._estimate(pos))
        out.timings = {**res.timings, **timings}
        self._time += time.perf_counter() - t0
        self._cpu += time.process_time() - c0
        return out

    def _wants_node(self, odo: np.ndarray) -> bool:
        if not self._nodes:
            return True
        d, a = pose_distance(self._odometry[self._nodes[-1].pos], odo)
        return d > self.cfg.node_distance or a > self.cfg.node_angle_deg

    def _estimate(self, pos: int) -> np.ndarray:
        """Current best pose of frame ``pos``: its node's estimate, then odometry."""
        k = self._frame_node[pos]
        if k < 0:
            return self._odometry[pos].copy()
        node = self._nodes[k]
        return self.graph.poses[k] @ se3.inverse(self._odometry[node.pos]) @ self._odometry[pos]

    # --------------------------------------------------------------------- graph
    def _add_node(self, pos: int, index: int, odo: np.ndarray, cloud: NodeCloud, timings: dict) -> None:
        t1 = time.perf_counter()
        fine = self.cfg.fine_distance_factor * self.voxel
        node = _Node(pos, index, self._travel, cloud)
        if not self._nodes:
            self.graph.add_node(odo)
        else:
            prev_id = len(self._nodes) - 1
            prev = self._nodes[prev_id]
            rel = se3.inverse(self._odometry[prev.pos]) @ odo          # prev_T_new
            self.graph.add_node(self.graph.poses[prev_id] @ rel)
            info = information_matrix(cloud.points, prev.cloud.points, rel, fine)
            if info[5, 5] < 6:  # consecutive views without overlap: keep the chain connected, weakly
                info = np.eye(6)
            self.graph.add_edge(prev_id + 1, prev_id, rel, info, loop=False)
        self._nodes.append(node)
        timings["loop_node"] += time.perf_counter() - t1
        self._search_loops(len(self._nodes) - 1, timings)

    def _search_loops(self, i: int, timings: dict) -> None:
        t1 = time.perf_counter()
        poses = np.array(self.graph.poses)
        path = np.array([n.path for n in self._nodes])
        ids = loop_candidates(poses, path, i, self.cfg, limit=CANDIDATE_POOL * self.cfg.max_candidates)
        guesses = {j: se3.inverse(poses[j]) @ poses[i] for j in ids}
        allowances = {j: drift_allowance(path[i] - path[j], self.cfg) for j in ids}
        ranked = rank_candidates(self._nodes[i].cloud, {j: self._nodes[j].cloud for j in ids}, guesses,
                                 allowances, self.cfg, self.voxel)
        accepted = False
        for j, _, _ in ranked:
            seed = int(np.random.SeedSequence([self.config.seed, i, j]).generate_state(1)[0])
            check = verify_loop(self._nodes[i].cloud, self._nodes[j].cloud, guesses[j], allowances[j], self.cfg,
                                self.config.icp, self.voxel, seed=seed)
            self.loops.append(self._record(i, j, check))
            if check.accepted:
                self.graph.add_edge(i, j, check.transformation, check.information, loop=True)
                accepted = True
                break
        self._candidates_seen += len(ids) - len(ranked)
        timings["loop_verify"] += time.perf_counter() - t1
        if accepted and self.cfg.optimize == "online":
            t2 = time.perf_counter()
            self._optimize()
            timings["loop_optimize"] += time.perf_counter() - t2

    def _record(self, i: int, j: int, check: LoopCheck) -> dict:
        ni, nj = self._nodes[i], self._nodes[j]
        return {"node_i": i, "node_j": j, "frame_i": ni.index, "frame_j": nj.index, "pos_i": ni.pos,
                "pos_j": nj.pos, "status": "accepted" if check.accepted else "rejected", "method": check.method,
                "fitness": check.fitness, "overlap": check.overlap, "rmse_m": check.rmse,
                "conditioning": check.conditioning, "predicted_overlap": check.predicted_overlap,
                "correction_m": check.correction[0], "correction_deg": check.correction[1],
                "allowance_m": check.allowance[0], "allowance_deg": check.allowance[1],
                "path_m": ni.path - nj.path, "reason": check.reason,
                "transformation": check.transformation.copy() if check.method != "none" else None,
                "guess": check.guess.copy()}

    def _optimize(self):
        c = self.cfg
        result = self.graph.optimize(max_correspondence_distance=c.fine_distance_factor * self.voxel,
                                     edge_prune_threshold=c.edge_prune_threshold,
                                     preference_loop_closure=c.preference_loop_closure, reference_node=0,
                                     max_iterations=c.max_iterations)
        self.graph.poses = [p.copy() for p in result.poses]
        # mark pruned loops (they stay in the graph: a later pass may accept them again)
        loop_ids = [k for k, e in enumerate(self.graph.edges) if e.loop]
        by_pair = {(r["node_i"], r["node_j"]): r for r in self.loops if r["status"] in ("accepted", "pruned")}
        for k in loop_ids:
            e = self.graph.edges[k]
            rec = by_pair.get((e.source, e.target))
            if rec is not None:
                rec["status"] = "accepted" if result.kept[k] else "pruned"
                rec["confidence"] = float(result.confidence[k])
        return result

    # ------------------------------------------------------------------- finish
    def finish(self) -> dict:
        """Final optimisation, per-frame correction and map rebuild (see the module docstring)."""
        extras: dict = {}
        base_finish = getattr(self.base, "finish", None)
        if callable(base_finish):
            extras.update(base_finish() or {})
            if "poses" in extras:  # a base that corrects its own poses: use them as the odometry
                self._odometry = [np.asarray(p, dtype=np.float64) for p in extras.pop("poses")]
        t0, c0 = time.perf_counter(), time.process_time()
        odometry = np.array(self._odometry) if self._odometry else np.zeros((0, 4, 4))
        node_pos = [n.pos for n in self._nodes]
        graph_before = np.array([odometry[p] for p in node_pos]) if node_pos else np.zeros((0, 4, 4))
        n_loops = len(self.graph.loop_edges)
        if n_loops:
            self._optimize()
        node_after = np.array(self.graph.poses) if node_pos else np.zeros((0, 4, 4))
        # frames before the first node (unusable first frames) follow node 0, the fixed reference
        frame_nodes = np.maximum(np.array(self._frame_node, dtype=np.int64), 0)
        if n_loops and len(odometry) and node_pos:
            corrected = propagate_corrections(odometry, frame_nodes, graph_before, node_after)
        else:
            corrected = odometry.copy()
        accepted = [r for r in self.loops if r["status"] == "accepted"]
        base_map = extras.pop("map", None)
        base_map = self.map if base_map is None else base_map
        extras.update({
            "poses": list(corrected),
            "poses_before_loops": list(odometry),
            "map_before_loops": base_map,
            "loops": self.loops,
            "loops_accepted": len(accepted),
            "loops_rejected": len(self.loops) - len(accepted),
            "loop_candidates_gated": self._candidates_seen,
            "loop_nodes": node_pos,
            "loop_graph": {"poses_before": graph_before, "poses_after": node_after,
                           "edges": [(e.source, e.target, bool(e.loop)) for e in self.graph.edges]},
        })
        if accepted and self._updates:
            extras["map"] = rebuild_map(self._updates, corrected, self.config.map)
        elif base_map is not None:
            extras["map"] = base_map
        self._time += time.perf_counter() - t0
        self._cpu += time.process_time() - c0
        extras["loop_closure_time_s"] = self._time
        extras["loop_closure_cpu_s"] = self._cpu
        return extras
