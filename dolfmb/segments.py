"""Sub-structuring (issue 10, item 2): a flexible body of ``segments = k`` is simulated as k bodies.

The paper's model is linear in each body's own frame: the elastic
displacements and section rotations are small against the body axes. A body
that bends far is cut into k equal segments joined rigidly (fixed joints),
each with its own floating frame carried by the exact rotation of the
inboard segment's tip section (``model.tip_frames = "exact"``, issue 10,
item 1): the rotation within one segment falls as 1/k, and the chain of
segments converges to the geometrically exact beam as k grows
(``tests/test_segments.py``: the elastica).

:func:`expand` makes the scene that is simulated: segment j (1-based) of body
``name`` is the body ``name/j`` of length ``length / k`` with ``cells / k``
cells and the body's section data; the hinges between segments are fixed
joints; distributed loads are moved onto the segments with ``x`` shifted to
the body's coordinate (:meth:`Expr.shifted`) (actuators and sensors on a
segmented body are not supported yet: a SceneError). :class:`Segments` maps the
channels back: the results keep one entry per physical body (its tip, its
elastic tip displacement and rotation in the axes of its root frame, its
centreline) and give the segments' own channels as ``segment_*``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .expressions import Expr
from .rotations import quaternion_from_dcm
from .scene import DistributedLoad, FlexibleBody, Joint, Scene, rotation_matrix


def segmented(scene: Scene) -> bool:
    """True when some flexible body of ``scene`` has more than one segment."""
    return any(isinstance(b, FlexibleBody) and b.segments > 1 for b in scene.bodies)


def _shift(value, offset: float):
    return value.shifted(offset) if isinstance(value, Expr) else value


@dataclasses.dataclass
class Segments:
    """Which bodies of the expanded scene make up each body of the physical scene.

    ``first[b]`` and ``count[b]``: the segments of physical body b; ``names``: the physical body names.
    """

    scene: Scene  # the physical scene
    first: list[int]
    count: list[int]

    @property
    def names(self) -> list[str]:
        return [b.name for b in self.scene.bodies]

    def body_of_segment(self) -> np.ndarray:
        """The physical body index of every segment (expanded body)."""
        return np.concatenate([np.full(n, b) for b, n in enumerate(self.count)])

    def physical(self, channels: dict, R: np.ndarray, A: np.ndarray) -> dict:
        """The channels of one record for the physical bodies, the segments' as ``segment_*``.

        ``channels``: those of the expanded scene (``tip_u``, ``tip_psi``, ``tip_position`` per segment);
        ``R`` (n, 3), ``A`` (n, 3, 3): the origins and direction cosines of the segment frames. A
        physical body's ``tip_u`` is its tip's displacement from the undeformed tip in the axes of its
        root frame, ``A_root (R_tip - R_root) - (length, 0, 0)``; ``tip_psi`` the rotation vector of
        the tip section against the root frame: ``C(tip_psi) = E(psi_last) A_last A_root^T`` with
        ``E(psi) = exp(-skew(psi))`` the exact tip frame (for one segment, the body's own values).
        """
        out = dict(channels)
        for key in ("tip_u", "tip_psi", "tip_position"):
            out[f"segment_{key}"] = channels[key]
        n = len(self.first)
        tip_u, tip_psi, tip_position = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        for b, (first, count) in enumerate(zip(self.first, self.count)):
            last = first + count - 1
            tip_position[b] = channels["tip_position"][last]
            if count == 1:
                tip_u[b], tip_psi[b] = channels["tip_u"][first], channels["tip_psi"][first]
                continue
            root = A[first]
            tip_u[b] = root @ (tip_position[b] - R[first]) - [self.scene.bodies[b].length, 0.0, 0.0]
            psi = channels["tip_psi"][last]
            angle = float(np.linalg.norm(psi))
            section = (rotation_matrix(psi / angle, angle).T if angle > 0 else np.eye(3)) @ A[last]
            q = quaternion_from_dcm(section @ root.T)  # the active rotation of the section from the root
            half = math.atan2(float(np.linalg.norm(q[1:])), float(q[0]))
            tip_psi[b] = q[1:] * (2.0 * half / math.sin(half)) if half > 0 else 2.0 * q[1:]
        out.update(tip_u=tip_u, tip_psi=tip_psi, tip_position=tip_position)
        for key in ("joint_force", "joint_moment"):  # a body's joint is its first segment's
            if key in channels:
                out[f"segment_{key}"] = channels[key]
                out[key] = channels[key][self.first]
        return out


def expand(scene: Scene) -> tuple[Scene, Segments]:
    """The scene with every body of ``segments = k > 1`` cut into k bodies (module docstring), and the map
    back to the bodies of ``scene``."""
    bodies, hinges, first, count = [], [], [], []
    parts: dict[str, list[tuple[str, float]]] = {}  # body -> (segment name, where it starts along the body)
    # a body mounted on a segmented body sits on its last segment (a tree's parent by name)
    tip_segment = {b.name: f"{b.name}/{b.segments}" for b in scene.bodies if getattr(b, "segments", 1) > 1}
    for b, body in enumerate(scene.bodies):
        if b > 0:
            hinges.append(scene.hinges[b - 1])
        first.append(len(bodies))
        k = body.segments if isinstance(body, FlexibleBody) else 1
        count.append(k)
        if body.parent in tip_segment:
            body = dataclasses.replace(body, parent=tip_segment[body.parent])
        if k == 1:
            bodies.append(body)
            parts[body.name] = [(body.name, 0.0)]
            continue
        length = body.length / k
        parts[body.name] = []
        for j in range(k):
            name = f"{body.name}/{j + 1}"
            mounting = {} if j == 0 else dict(parent=None, mount=None, mount_rotation=(0.0, 0.0, 0.0), joint=None)
            bodies.append(dataclasses.replace(body, name=name, length=length, cells=body.cells // k, segments=1,
                                              **mounting))
            parts[body.name].append((name, j * length))
            if j < k - 1:
                hinges.append(Joint(kind="fixed"))
    loads = [DistributedLoad(body=name, force=tuple(_shift(v, start) for v in load.force),
                             torque=tuple(_shift(v, start) for v in load.torque))
             for load in scene.loads for name, start in parts[load.body]]
    expanded = dataclasses.replace(scene, bodies=bodies, hinges=hinges, loads=loads)
    return expanded, Segments(scene, first, count)

