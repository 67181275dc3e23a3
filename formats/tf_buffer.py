"""A TF buffer of our own (no ROS): ``/tf`` and ``/tf_static`` in, rigid transforms out.

Frames form a tree: every child frame has one parent (the first one seen; later conflicting
parents are counted and reported by `frames()`). Static transforms (``/tf_static``) are
timeless. Dynamic ones are interpolated at the lookup time — linear in translation, slerp
in rotation — between the nearest samples before and after it, which must be at most
``max_pose_gap`` seconds apart; there is no extrapolation. Leading slashes of ROS 1 frame
names are dropped, as tf2 does.

``lookup(target, source, t)`` returns the 4x4 matrix ``T_target_source`` that maps points
expressed in ``source`` into ``target`` (tf2's ``lookupTransform(target, source, t)``).
Failures raise `TransformError` naming the missing link or the offending gap.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapqual.core.errors import TransformError
from mapqual.core.transforms import make_pose, quat_normalize, quat_slerp


def _clean(frame: str) -> str:
    return str(frame).lstrip("/")


def _fmt_t(ns: int) -> str:
    return f"{ns * 1e-9:.3f} s"


@dataclass
class _Edge:
    parent: str
    child: str
    static: bool = False
    stamps: list = field(default_factory=list)
    trans: list = field(default_factory=list)
    quats: list = field(default_factory=list)
    _arrays: tuple | None = None

    def add(self, stamp_ns: int, t, q) -> None:
        self.stamps.append(int(stamp_ns))
        self.trans.append(np.asarray(t, dtype=np.float64))
        self.quats.append(np.asarray(q, dtype=np.float64))
        self._arrays = None

    def arrays(self):
        if self._arrays is None:
            st = np.asarray(self.stamps, dtype=np.int64)
            order = np.argsort(st, kind="stable")
            st, tr, qu = st[order], np.asarray(self.trans)[order], np.asarray(self.quats)[order]
            # duplicate stamps: keep the last one received
            keep = np.ones(st.size, bool)
            keep[:-1] = st[1:] != st[:-1]
            self._arrays = (st[keep], tr[keep], qu[keep])
        return self._arrays


class TfBuffer:
    """Transforms from ``/tf`` and ``/tf_static`` with interpolated lookups."""

    def __init__(self, max_pose_gap: float = 0.1, source: str = "") -> None:
        if not np.isfinite(max_pose_gap) or max_pose_gap < 0:
            raise TransformError(f"--max-pose-gap must be a non-negative number of seconds; got {max_pose_gap!r}")
        self.max_pose_gap = float(max_pose_gap)
        self.source = source  # file name for error messages
        self._edges: dict[str, _Edge] = {}  # child -> edge
        self.conflicts: dict[str, set] = {}  # child -> other parents seen

    # feeding ---------------------------------------------------------------------------
    def add_transform(self, parent: str, child: str, stamp_ns: int, translation, quat, static: bool = False) -> None:
        parent, child = _clean(parent), _clean(child)
        if parent == child:
            raise TransformError(f"{self.source}: transform from frame {parent!r} to itself")
        t = np.asarray(translation, dtype=np.float64)
        if not np.all(np.isfinite(t)):
            raise TransformError(f"{self.source}: transform {parent!r} -> {child!r} at {_fmt_t(stamp_ns)} is not finite: {t!r}")
        q = quat_normalize(quat)
        edge = self._edges.get(child)
        if edge is None:
            edge = self._edges[child] = _Edge(parent, child, static)
        elif edge.parent != parent:
            self.conflicts.setdefault(child, set()).add(parent)
            return
        if static:
            edge.static = True
            edge.stamps, edge.trans, edge.quats, edge._arrays = [], [], [], None
            edge.add(stamp_ns, t, q)
        elif not edge.static:
            edge.add(stamp_ns, t, q)

    def add_tf_message(self, msg, static: bool = False) -> None:
        """Feed a ``tf2_msgs/TFMessage`` (ROS 1 or ROS 2, deserialised by rosbags)."""
        for ts in msg.transforms:
            st = ts.header.stamp
            tr, rot = ts.transform.translation, ts.transform.rotation
            self.add_transform(
                ts.header.frame_id,
                ts.child_frame_id,
                int(st.sec) * 1_000_000_000 + int(st.nanosec),
                (tr.x, tr.y, tr.z),
                (rot.x, rot.y, rot.z, rot.w),
                static=static,
            )

    # queries ---------------------------------------------------------------------------
    @property
    def frame_names(self) -> list[str]:
        names = set(self._edges)
        names.update(e.parent for e in self._edges.values())
        return sorted(names)

    def _chain(self, frame: str) -> list[str]:
        """[frame, parent, grandparent, ..., root]."""
        out = [frame]
        seen = {frame}
        while out[-1] in self._edges:
            p = self._edges[out[-1]].parent
            if p in seen:
                raise TransformError(f"{self.source}: TF frames form a loop through {p!r}")
            out.append(p)
            seen.add(p)
        return out

    def _edge_at(self, edge: _Edge, t_ns: int) -> np.ndarray:
        st, tr, qu = edge.arrays()
        if edge.static:
            return make_pose(tr[0], qu[0])
        link = f"{edge.parent!r}->{edge.child!r}"
        i = int(np.searchsorted(st, t_ns, side="left"))
        if i < st.size and st[i] == t_ns:
            return make_pose(tr[i], qu[i])
        if i == 0 or i == st.size:
            side, ref = ("before the first", st[0]) if i == 0 else ("after the last", st[-1])
            raise TransformError(
                f"{self.source}: no {link} transform at {_fmt_t(t_ns)}: that is {abs(t_ns - ref) * 1e-9:.3f} s "
                f"{side} sample ({_fmt_t(int(ref))}); mapqual does not extrapolate"
            )
        t0, t1 = int(st[i - 1]), int(st[i])
        gap = (t1 - t0) * 1e-9
        if gap > self.max_pose_gap:
            raise TransformError(
                f"{self.source}: nearest {link} samples at {_fmt_t(t0)} and {_fmt_t(t1)} are {gap:.3g} s apart "
                f"> --max-pose-gap {self.max_pose_gap:g} (lookup at {_fmt_t(t_ns)})"
            )
        a = (t_ns - t0) / (t1 - t0)
        return make_pose((1 - a) * tr[i - 1] + a * tr[i], quat_slerp(qu[i - 1], qu[i], a))

    def lookup(self, target: str, source: str, t_ns: int) -> np.ndarray:
        """4x4 ``T_target_source`` at time ``t_ns`` (maps source-frame points into target)."""
        target, source = _clean(target), _clean(source)
        if target == source:
            return np.eye(4)
        known = self.frame_names
        for f in (target, source):
            if f not in known:
                raise TransformError(
                    f"{self.source}: frame {f!r} does not appear in /tf or /tf_static "
                    f"(known frames: {', '.join(known) or 'none'})"
                )
        up_s, up_t = self._chain(source), self._chain(target)
        common = next((f for f in up_s if f in set(up_t)), None)
        if common is None:
            # The link that would connect the trees: the deepest frame of the target's tree
            # (e.g. 'odom' under 'map') as parent of the root of the source's tree.
            tree = [self._chain(f) for f in known]
            tree = [c for c in tree if c[-1] == up_t[-1]]
            deepest = max(tree, key=lambda c: (len(c), c[0] == target, [-ord(ch) for ch in c[0]]))
            raise TransformError(
                f"{self.source}: no transform from {source!r} to {target!r}: missing link "
                f"{deepest[0]!r} -> {up_s[-1]!r} (known chains: {' -> '.join(reversed(deepest))}; "
                f"{' -> '.join(reversed(up_s))})"
            )
        T_c_s = np.eye(4)
        for f in up_s[: up_s.index(common)]:
            T_c_s = self._edge_at(self._edges[f], t_ns) @ T_c_s
        T_c_t = np.eye(4)
        for f in up_t[: up_t.index(common)]:
            T_c_t = self._edge_at(self._edges[f], t_ns) @ T_c_t
        R, p = T_c_t[:3, :3], T_c_t[:3, 3]
        T_t_c = np.eye(4)
        T_t_c[:3, :3] = R.T
        T_t_c[:3, 3] = -R.T @ p
        return T_t_c @ T_c_s

    def can_transform(self, target: str, source: str, t_ns: int) -> bool:
        try:
            self.lookup(target, source, t_ns)
            return True
        except TransformError:
            return False

    def frames(self) -> list[dict]:
        """The tree for `mapqual info`: one row per frame (roots have parent None)."""
        rows = []
        for name in self.frame_names:
            e = self._edges.get(name)
            if e is None:
                rows.append({"frame": name, "parent": None, "static": None, "samples": 0, "rate_hz": None})
                continue
            st = e.arrays()[0]
            span = (st[-1] - st[0]) * 1e-9 if st.size > 1 else 0.0
            rows.append(
                {
                    "frame": name,
                    "parent": e.parent,
                    "static": bool(e.static),
                    "samples": int(st.size),
                    "rate_hz": round((st.size - 1) / span, 3) if span > 0 else None,
                    "first_s": float(st[0] * 1e-9),
                    "last_s": float(st[-1] * 1e-9),
                    **({"conflicting_parents": sorted(self.conflicts[name])} if name in self.conflicts else {}),
                }
            )
        return rows
