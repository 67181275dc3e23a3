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

import bisect
import math

import numpy as np

from mapqual.core.base.errors import TransformError


def _clean(frame: str) -> str:
    return str(frame).lstrip("/")


def _fmt_t(ns: int) -> str:
    return f"{ns * 1e-9:.3f} s"


def _unit_quat(q, where: str) -> tuple[float, float, float, float]:
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n == 0.0:
        raise TransformError(f"{where}: quaternion is not finite or has zero norm: {(x, y, z, w)!r}")
    return x / n, y / n, z / n, w / n


def _matrix(t, q) -> np.ndarray:
    """4x4 pose of a translation and a unit quaternion (x, y, z, w), scalar arithmetic."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), t[0]],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w), t[1]],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y), t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _slerp(q0, q1, a: float):
    """Shortest-arc slerp of unit quaternions (normalised lerp when nearly parallel)."""
    d = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
    if d < 0.0:
        q1, d = tuple(-v for v in q1), -d
    if d > 0.9995:
        q = [u + a * (v - u) for u, v in zip(q0, q1)]
    else:
        th = math.acos(d)
        s = math.sin(th)
        k0, k1 = math.sin((1 - a) * th) / s, math.sin(a * th) / s
        q = [k0 * u + k1 * v for u, v in zip(q0, q1)]
    n = math.sqrt(sum(v * v for v in q))
    return tuple(v / n for v in q)


class _Edge:
    """One parent -> child link: timeless (static) or samples kept sorted by stamp."""

    __slots__ = ("parent", "child", "static", "stamps", "trans", "quats", "_static_matrix")

    def __init__(self, parent: str, child: str, static: bool) -> None:
        self.parent, self.child, self.static = parent, child, static
        self.stamps: list[int] = []
        self.trans: list[tuple] = []
        self.quats: list[tuple] = []
        self._static_matrix: np.ndarray | None = None

    def add(self, stamp_ns: int, t: tuple, q: tuple) -> None:
        st = self.stamps
        if not st or stamp_ns > st[-1]:
            st.append(stamp_ns)
            self.trans.append(t)
            self.quats.append(q)
            return
        i = bisect.bisect_left(st, stamp_ns)
        if i < len(st) and st[i] == stamp_ns:  # same stamp again: keep the last one received
            self.trans[i], self.quats[i] = t, q
        else:
            st.insert(i, stamp_ns)
            self.trans.insert(i, t)
            self.quats.insert(i, q)

    def set_static(self, t: tuple, q: tuple, stamp_ns: int) -> None:
        self.static = True
        self.stamps, self.trans, self.quats = [stamp_ns], [t], [q]
        self._static_matrix = _matrix(t, q)


class TfBuffer:
    """Transforms from ``/tf`` and ``/tf_static`` with interpolated lookups."""

    def __init__(self, max_pose_gap: float = 0.1, source: str = "") -> None:
        if not np.isfinite(max_pose_gap) or max_pose_gap < 0:
            raise TransformError(
                f"--max-pose-gap must be a non-negative number of seconds; got {max_pose_gap!r}"
            )
        self.max_pose_gap = float(max_pose_gap)
        self.source = source  # file name for error messages
        self._edges: dict[str, _Edge] = {}  # child -> edge
        self._chains: dict[str, list[str]] = {}  # frame -> [frame, parent, ..., root] (cache)
        self._frames: set[str] = set()
        self.conflicts: dict[str, set] = {}  # child -> other parents seen

    # feeding ---------------------------------------------------------------------------
    def add_transform(
        self, parent: str, child: str, stamp_ns: int, translation, quat, static: bool = False
    ) -> None:
        parent, child = _clean(parent), _clean(child)
        if parent == child:
            raise TransformError(f"{self.source}: transform from frame {parent!r} to itself")
        t = tuple(float(v) for v in translation)
        if not all(math.isfinite(v) for v in t):
            raise TransformError(
                f"{self.source}: transform {parent!r} -> {child!r} at {_fmt_t(stamp_ns)} is not finite: {t!r}"
            )
        q = _unit_quat(quat, f"{self.source}: transform {parent!r} -> {child!r} at {_fmt_t(stamp_ns)}")
        edge = self._edges.get(child)
        if edge is None:
            edge = self._edges[child] = _Edge(parent, child, static)
            self._frames.update((parent, child))
            self._chains.clear()
        elif edge.parent != parent:
            self.conflicts.setdefault(child, set()).add(parent)
            return
        if static:
            edge.set_static(t, q, int(stamp_ns))
        elif not edge.static:
            edge.add(int(stamp_ns), t, q)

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
        return sorted(self._frames)

    def parent_of(self, frame: str) -> str | None:
        e = self._edges.get(_clean(frame))
        return None if e is None else e.parent

    def _chain(self, frame: str) -> list[str]:
        """[frame, parent, grandparent, ..., root] (cached until a new link appears)."""
        out = self._chains.get(frame)
        if out is not None:
            return out
        out = [frame]
        seen = {frame}
        while out[-1] in self._edges:
            p = self._edges[out[-1]].parent
            if p in seen:
                raise TransformError(f"{self.source}: TF frames form a loop through {p!r}")
            out.append(p)
            seen.add(p)
        self._chains[frame] = out
        return out

    def _edge_at(self, edge: _Edge, t_ns: int) -> np.ndarray:
        if edge.static:
            assert edge._static_matrix is not None  # set with static
            return edge._static_matrix
        st = edge.stamps
        link = f"{edge.parent!r}->{edge.child!r}"
        i = bisect.bisect_left(st, t_ns)
        if i < len(st) and st[i] == t_ns:
            return _matrix(edge.trans[i], edge.quats[i])
        if i == 0 or i == len(st):
            side, ref = ("before the first", st[0]) if i == 0 else ("after the last", st[-1])
            raise TransformError(
                f"{self.source}: no {link} transform at {_fmt_t(t_ns)}: that is {abs(t_ns - ref) * 1e-9:.3f} "
                f"s {side} sample ({_fmt_t(int(ref))}); mapqual does not extrapolate"
            )
        t0, t1 = st[i - 1], st[i]
        gap = (t1 - t0) * 1e-9
        if gap > self.max_pose_gap:
            raise TransformError(
                f"{self.source}: nearest {link} samples at {_fmt_t(t0)} and {_fmt_t(t1)} are {gap:.3g} s "
                f"apart > --max-pose-gap {self.max_pose_gap:g} (lookup at {_fmt_t(t_ns)})"
            )
        a = (t_ns - t0) / (t1 - t0)
        p0, p1 = edge.trans[i - 1], edge.trans[i]
        return _matrix([u + a * (v - u) for u, v in zip(p0, p1)], _slerp(edge.quats[i - 1], edge.quats[i], a))

    def lookup(self, target: str, source: str, t_ns: int) -> np.ndarray:
        """4x4 ``T_target_source`` at time ``t_ns`` (maps source-frame points into target)."""
        target, source = _clean(target), _clean(source)
        if target == source:
            return np.eye(4)
        for f in (target, source):
            if f not in self._frames:
                known = self.frame_names
                raise TransformError(
                    f"{self.source}: frame {f!r} does not appear in /tf or /tf_static "
                    f"(known frames: {', '.join(known) or 'none'})"
                )
        up_s, up_t = self._chain(source), self._chain(target)
        common = next((f for f in up_s if f in set(up_t)), None)
        if common is None:
            # The link that would connect the trees: the deepest frame of the target's tree
            # (e.g. 'odom' under 'map') as parent of the root of the source's tree.
            tree = [self._chain(f) for f in self.frame_names]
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
        rows: list[dict] = []
        for name in self.frame_names:
            e = self._edges.get(name)
            if e is None:
                rows.append({"frame": name, "parent": None, "static": None, "samples": 0, "rate_hz": None})
                continue
            st = e.stamps
            span = (st[-1] - st[0]) * 1e-9 if len(st) > 1 else 0.0
            rows.append(
                {
                    "frame": name,
                    "parent": e.parent,
                    "static": bool(e.static),
                    "samples": len(st),
                    "rate_hz": round((len(st) - 1) / span, 3) if span > 0 else None,
                    "first_s": float(st[0] * 1e-9),
                    "last_s": float(st[-1] * 1e-9),
                    **(
                        {"conflicting_parents": sorted(self.conflicts[name])}
                        if name in self.conflicts
                        else {}
                    ),
                }
            )
        return rows
