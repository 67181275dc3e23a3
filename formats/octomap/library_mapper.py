"""The real OctoMap (pyoctomap) behind the mapper interface: ``mapqual build-map --engine octomap``.

It lives in `formats` because what it hands back is OctoMap's own byte stream (``OcTree.write``),
read by this package's codec (`mapqual.formats.octomap.tree_files`); the science it wraps is
the library's, the filtering before it is `mapqual.core.mapping.mapper`'s.
"""

from __future__ import annotations

import time

import numpy as np

from mapqual.core.base.errors import MappingError
from mapqual.core.base.grid import VoxelGrid
from mapqual.core.base.scan import Scan
from mapqual.core.mapping.config import CLAMP_MAX, CLAMP_MIN, MAX_RANGE, PROB_HIT, PROB_MISS, RES
from mapqual.core.mapping.mapper import (
    MapperStats,
    check_max_range,
    check_res,
    check_sensor_model,
    check_z_range,
    prepare_points,
)
from mapqual.formats.octomap.tree_files import parse_octree_bytes


class OctoMapLibraryMapper:
    """The real OctoMap (pyoctomap) behind the mapper interface (``--engine octomap``).

    Same point filtering as `OccupancyMapper`, then ``OcTree.insertPointCloud(points,
    origin, max_range, lazy_eval=True)`` per scan; ``finish()`` runs
    ``updateInnerOccupancy()``. Outputs go through OctoMap's own serialisers:
    ``ot_bytes()`` is ``OcTree.write()``; ``bt_bytes()`` is ``OcTree.writeBinary()``, which
    turns the tree in memory into max-likelihood and prunes it (call it last).
    """

    def __init__(
        self,
        res=RES,
        max_range=MAX_RANGE,
        prob_hit=PROB_HIT,
        prob_miss=PROB_MISS,
        clamp_min=CLAMP_MIN,
        clamp_max=CLAMP_MAX,
        z_range=None,
        threads=None,
        frame_id="map",
    ):
        try:
            import pyoctomap
        except ImportError as err:  # pragma: no cover - pyoctomap is a dependency
            raise MappingError("--engine octomap needs the pyoctomap package") from err
        res = check_res(res)
        check_sensor_model(prob_hit, prob_miss, clamp_min, clamp_max)
        self.res = res
        self.max_range = check_max_range(max_range)
        self.z_range = check_z_range(z_range)
        self.frame_id = frame_id
        self.threads = 1
        self.stats = MapperStats()
        self._params = dict(
            prob_hit=float(prob_hit),
            prob_miss=float(prob_miss),
            clamp_min=float(clamp_min),
            clamp_max=float(clamp_max),
        )
        self.tree = pyoctomap.OcTree(res)
        self.tree.setProbHit(float(prob_hit))
        self.tree.setProbMiss(float(prob_miss))
        self.tree.setClampingThresMin(float(clamp_min))
        self.tree.setClampingThresMax(float(clamp_max))
        self._finished = False

    @property
    def parameters(self) -> dict:
        return {
            "engine": "octomap",
            "res": self.res,
            "max_range": self.max_range,
            **self._params,
            "z_range": list(self.z_range) if self.z_range else None,
            "threads": 1,
        }

    def insert_scan(self, scan: Scan) -> int:
        return self.insert_points(scan.points, scan.origin)

    def insert_points(self, points, origin) -> int:
        t0 = time.perf_counter()
        pts, o, _ = prepare_points(points, origin, self.z_range, self.stats, self.res, self.max_range)
        if pts.shape[0]:
            if self.max_range is not None:  # the same count as the native engine's (OctoMap keeps none)
                from mapqual.core.base.raytrace import count_truncated

                self.stats.rays_truncated += count_truncated(o.astype(np.float32), pts, self.max_range)
            mr = -1.0 if self.max_range is None else self.max_range
            self.tree.insertPointCloud(pts.astype(np.float64), o, mr, True, False)
            self._finished = False
        self.stats.seconds += time.perf_counter() - t0
        return int(pts.shape[0])

    def flush(self) -> None:
        """Nothing is queued; present for the mapper interface."""

    def finish(self) -> None:
        if not self._finished:
            t0 = time.perf_counter()
            self.tree.updateInnerOccupancy()
            self.stats.seconds += time.perf_counter() - t0
            self._finished = True

    def ot_bytes(self) -> bytes:
        self.finish()
        data = self.tree.write()
        if not data:
            raise MappingError("OctoMap could not serialise the tree")
        return bytes(data)

    def bt_bytes(self) -> bytes:
        self.finish()
        data = self.tree.writeBinary()
        if not data:
            raise MappingError("OctoMap could not serialise the tree")
        return bytes(data)

    def _leaves(self):
        return parse_octree_bytes(self.ot_bytes(), "pyoctomap tree")

    def memory_bytes(self) -> int:
        return int(self.tree.memoryUsage())

    def counts(self) -> dict:
        return self._leaves().counts()

    def to_octree_nodes(self) -> tuple[np.ndarray, np.ndarray]:
        lv = self._leaves()
        if np.any(lv.depth != 16):  # lazy_eval never prunes; be safe anyway
            lv = lv.expanded()
        return lv.keys, lv.values

    def to_grid(self, key_min=None, key_max=None, metadata: dict | None = None) -> VoxelGrid:
        meta = {"engine": "octomap", "parameters": self.parameters, "stats": self.stats.as_dict()}
        meta.update(metadata or {})
        g = self._leaves().to_grid(key_min=key_min, key_max=key_max, frame_id=self.frame_id)
        g.metadata.update(meta)
        return g
