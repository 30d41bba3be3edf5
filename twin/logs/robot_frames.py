"""The robot itself in a log, for Foxglove's 3D panel: each arm's URDF (link names prefixed
with `<arm>/`, so two arms never share a frame) and every link's transform from the twin's FK.

`/tf` then holds, per arm, `world -> <arm>_base` (the base placement), `<arm>_base ->
<arm>/<root link>` (identity: the URDF's root is the twin's base frame), one transform per
URDF joint (parent link -> child link, fixed joints included, so the tree is whole without
the URDF layer's help) and `<arm>_base -> <arm>_tool` (the tool pose, as before).
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

import robots as robot_models
from robots.model import Robot


@dataclass(frozen=True)
class LinkTree:
    """One robot's links as Foxglove frames: (parent, child) per URDF joint in tree order."""

    robot: str
    root: str
    joints: tuple[tuple[str, str], ...]  # (parent link, child link), parents first
    urdf: str  # the URDF text (unprefixed)

    def pairs(self, arm: str) -> list[tuple[str, str]]:
        """(parent frame, child frame) of every transform this arm puts on /tf."""
        p = f"{arm}/"
        return [
            ("world", f"{arm}_base"),
            (f"{arm}_base", p + self.root),
            *[(p + a, p + b) for a, b in self.joints],
            (f"{arm}_base", f"{arm}_tool"),
        ]

    def links(self, arm: str) -> list[str]:
        return [f"{arm}/{self.root}"] + [f"{arm}/{b}" for _, b in self.joints]

    def prefixed_urdf(self, arm: str) -> str:
        """The URDF with every link (and joint) name prefixed `<arm>/`."""
        root = ET.fromstring(self.urdf)
        root.set("name", f"{arm}/{root.get('name', self.robot)}")
        for el in root.iter():
            if el.tag in ("link", "joint") and el.get("name"):
                el.set("name", f"{arm}/{el.get('name')}")
            elif el.tag in ("parent", "child") and el.get("link"):
                el.set("link", f"{arm}/{el.get('link')}")
        return ET.tostring(root, encoding="unicode")


@functools.cache
def link_tree(robot: str) -> LinkTree | None:
    """The link tree of a robot with a URDF on disk (None: no URDF, e.g. a JIGSAWS arm)."""
    try:
        r = robot_models.load(robot)
    except Exception:  # an unknown robot: the caller has refused it already
        return None
    if r.urdf_path is None or not r.urdf_path.exists():
        return None
    text = r.urdf_path.read_text()
    root = ET.fromstring(text)
    edges = {}
    for j in root.findall("joint"):
        parent, child = j.find("parent"), j.find("child")
        if parent is not None and child is not None:
            edges[child.get("link")] = parent.get("link")
    links = [link.get("name") for link in root.findall("link")]
    roots = [name for name in links if name not in edges]
    if len(roots) != 1 or not all(r.model.existFrame(name) for name in links):
        return None
    order, todo = [], [roots[0]]
    while todo:  # breadth first: a parent's transform comes before its children's
        a = todo.pop(0)
        kids = [c for c, p in edges.items() if p == a]
        order += [(a, c) for c in kids]
        todo += kids
    return LinkTree(robot, roots[0], tuple(order), text)


class LinkFK:
    """Per sample, the parent -> child transform of every URDF joint of one robot."""

    def __init__(self, robot: Robot, tree: LinkTree) -> None:
        self.robot, self.tree = robot, tree
        self.data = robot.new_data()
        names = [tree.root] + [b for _, b in tree.joints]
        self.ids = [robot.model.getFrameId(n, pin.BODY) for n in names]
        index = {n: i for i, n in enumerate(names)}
        self.parent = np.array([index[a] for a, _ in tree.joints], int)
        self.child = np.array([index[b] for _, b in tree.joints], int)
        self.parent_l, self.child_l = self.parent.tolist(), self.child.tolist()
        self.tool = robot.tool_frame_id

    def transforms(self, q: np.ndarray, jaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """([N, J, 4, 4] joint transforms, [N, 4, 4] tool poses in the base frame) for N
        samples (q [N, nq], jaw [N])."""
        model, data = self.robot.model, self.data
        n = len(q)
        world = np.empty((n, len(self.ids) + 1, 4, 4))
        ids = [*self.ids, self.tool]
        for i in range(n):
            pin.framesForwardKinematics(model, data, self.robot.configuration(q[i], float(jaw[i])))
            for k, fid in enumerate(ids):
                world[i, k] = data.oMf[fid].homogeneous
        return relative(world[:, self.parent], world[:, self.child]), world[:, -1]

    def one(self, q: np.ndarray, jaw: float) -> tuple[list, pin.SE3]:
        """One sample: the joint transforms as pinocchio SE3 (parent -> child), the tool pose."""
        pin.framesForwardKinematics(self.robot.model, self.data, self.robot.configuration(q, jaw))
        oMf = self.data.oMf
        ids = self.ids
        links = [
            oMf[ids[a]].actInv(oMf[ids[b]])
            for a, b in zip(self.parent_l, self.child_l, strict=True)
        ]
        return links, oMf[self.tool]


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """inv(a) @ b for stacks of rigid transforms."""
    R = np.swapaxes(a[..., :3, :3], -1, -2)
    out = np.zeros(np.broadcast_shapes(a.shape, b.shape))
    out[..., :3, :3] = R @ b[..., :3, :3]
    out[..., :3, 3] = (R @ (b[..., :3, 3] - a[..., :3, 3])[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def quats(R: np.ndarray) -> np.ndarray:
    """[..., 3, 3] rotation matrices -> [..., 4] unit quaternions (x, y, z, w), the branch on
    the largest of (w, x, y, z) as `twin.logs.writer.quat` takes it."""
    m = R.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    tr = m00 + m11 + m22
    which = np.argmax(np.stack([tr, m00, m11, m22]), axis=0)  # the first of equals
    q = np.empty((len(m), 4))
    d = [m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]]
    s_ = [m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]]
    cases = [
        (1.0 + tr, (d[0], d[1], d[2], None)),
        (1.0 + m00 - m11 - m22, (None, s_[0], s_[1], d[0])),
        (1.0 - m00 + m11 - m22, (s_[0], None, s_[2], d[1])),
        (1.0 - m00 - m11 + m22, (s_[1], s_[2], None, d[2])),
    ]
    for k, (arg, parts) in enumerate(cases):
        sel = which == k
        if not sel.any():
            continue
        s = 2.0 * np.sqrt(np.maximum(arg[sel], 0.0))
        for j, v in enumerate(parts):
            q[sel, j] = 0.25 * s * s / s if v is None else v[sel] / s
    return q.reshape(R.shape[:-2] + (4,))
