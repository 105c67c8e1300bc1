"""Views of a radar frame that its physics leaves alike, and the merging of boxes found in several.

A view (mirror, theta) of a frame in the sensor frame is the mirror about the boresight (the x axis:
y -> -y, azimuth -> -azimuth, heading -> -heading), when `mirror`, followed by a rotation by `theta`
about the sensor ((x, y) and heading turned, azimuth += theta). Neither changes a range or a radial
velocity, so the Doppler stays as it is; the view of a real frame is a frame the radar could have
measured (up to the field of view, whose edges turn with it). Training augments with these views
(`data.augment`); test-time augmentation (`DetectConfig.mirror_tta`, `DetectConfig.rotation_tta_deg`)
runs the network on several and merges their boxes with `merge_views`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np

from perception.types import PointCloud

__all__ = ["merge_views", "unview_boxes", "view_boxes", "view_cloud", "wrap_angle"]


def wrap_angle(a):
    """Angle(s) wrapped into [-pi, pi] (by arctan2: the training data's convention, bit for bit)."""
    return np.arctan2(np.sin(a), np.cos(a))


def _view(x, y, angle, mirror: bool, theta: float):
    """(x, y, angle) of points or boxes seen in view (mirror, theta); new arrays, the given ones unchanged."""
    if mirror:
        y, angle = -y, -angle
    c, s = np.cos(theta), np.sin(theta)
    return c * x - s * y, s * x + c * y, wrap_angle(angle + theta)


def view_cloud(pc: PointCloud, mirror: bool, theta: float) -> PointCloud:
    """The point cloud seen in view (mirror, theta): x, y, azimuth changed; every other field kept."""
    d = pc.data.copy()
    d["x"], d["y"], d["azimuth"] = _view(d["x"], d["y"], d["azimuth"], mirror, theta)
    return PointCloud(d, pc.t)


def view_boxes(boxes: np.ndarray, mirror: bool, theta: float) -> np.ndarray:
    """Boxes (K, 5: x, y, length, width, heading) seen in view (mirror, theta); a new array."""
    b = np.array(boxes, dtype=np.float64).reshape(-1, 5)
    b[:, 0], b[:, 1], b[:, 4] = _view(b[:, 0], b[:, 1], b[:, 4], mirror, theta)
    return b


def unview_boxes(boxes: np.ndarray, mirror: bool, theta: float) -> np.ndarray:
    """Boxes found in view (mirror, theta) back in the frame's own coordinates (`view_boxes` undone)."""
    b = view_boxes(boxes, False, -theta)
    if mirror:
        b[:, 1] = -b[:, 1]
        b[:, 4] = -b[:, 4]
    return b


def merge_views(views: Sequence[tuple[np.ndarray, np.ndarray]], threshold: float, gate_m: float = 1.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Merge the boxes (K, 5: x, y, length, width, heading) and scores (K,) that n views of one frame gave,
    all in the frame's coordinates, into one list (test-time augmentation).

    Greedy, best score first: each box not yet used seeds a group and takes from every other view its
    nearest unused box whose centre lies within `gate_m` of the seed's. A group becomes one box:
    centre and size the members' means; heading their axial mean (members pointing more than 90 deg away
    from the seed's heading turned by pi), pointed the way that carries the larger sum of the members'
    scores; score the sum of the members' scores over n, so that a box seen in a few views only needs a
    high score to stay; groups under `threshold` are dropped. No view is preferred, so views that come in
    mirror pairs give a mirror-equivariant detector. Returns (boxes, scores), best first."""
    if not views:
        raise ValueError("views must hold at least one (boxes, scores) pair")
    if not (isinstance(gate_m, numbers.Real) and math.isfinite(gate_m) and gate_m > 0):
        raise ValueError(f"gate_m must be a finite number > 0, got {gate_m!r}")
    boxes = [np.asarray(b, dtype=np.float64).reshape(-1, 5) for b, _ in views]
    scores = [np.asarray(s, dtype=np.float64).reshape(-1) for _, s in views]
    for v, (b, s) in enumerate(zip(boxes, scores)):
        if len(b) != len(s):
            raise ValueError(f"view {v}: {len(b)} boxes but {len(s)} scores")
    n = len(views)
    used = [np.zeros(len(b), bool) for b in boxes]
    pool = sorted(((-float(s[i]), v, i) for v, s in enumerate(scores) for i in range(len(s))))
    rows, out_scores = [], []
    for _neg, v, i in pool:
        if used[v][i]:
            continue
        used[v][i] = True
        seed = boxes[v][i]
        members, member_scores = [seed], [scores[v][i]]
        for w in range(n):
            if w == v or not len(boxes[w]):
                continue
            d = np.hypot(boxes[w][:, 0] - seed[0], boxes[w][:, 1] - seed[1])
            d[used[w] | ~np.isfinite(d)] = np.inf  # a box with a NaN centre joins nothing
            j = int(np.argmin(d))
            if d[j] <= gate_m:
                used[w][j] = True
                members.append(boxes[w][j])
                member_scores.append(scores[w][j])
        m, ms = np.array(members), np.array(member_scores)
        box = m.mean(0)
        along = np.cos(m[:, 4] - seed[4]) >= 0.0
        axis = np.where(along, m[:, 4], m[:, 4] + np.pi)
        heading = math.atan2(np.sin(axis).sum(), np.cos(axis).sum())
        if ms[~along].sum() > ms[along].sum():
            heading += math.pi
        box[4] = float(wrap_angle(heading))
        score = float(ms.sum()) / n
        if score >= threshold:
            rows.append(box)
            out_scores.append(score)
    if not rows:
        return np.zeros((0, 5)), np.zeros(0)
    b, s = np.array(rows), np.array(out_scores)
    order = np.lexsort((b[:, 1], b[:, 0], -s))
    return b[order], s[order]
