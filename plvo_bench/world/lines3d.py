"""3D line ground truth: the feature edges of the world's meshes.

Rule (applied per object, or per group of objects that share edges, e.g. a building's
walls and its glass panes):

1. Vertices are merged by position (trimesh's merge tolerance), so separately built but
   touching parts of one mesh become adjacent.
2. A mesh edge is a **line** when it is
   - a *crease*: the angle between the normals of its two adjacent faces exceeds
     ``CREASE_ANGLE_DEG`` = 30 degrees (box corners, window reveals, curbs: 90 degrees;
     the 22.5 degree facets of the 16-sided round poles are *not* lines, their outline is
     a view-dependent silhouette, not a 3D line: :mod:`plvo_bench.gt.silhouettes` labels
     it per view from ``World.cylinders``), or
   - a *boundary* edge (only one adjacent face): the outline of open meshes such as the
     5 mm lane-marking and crosswalk quads, or the base of a wall standing on the ground.
3. Adjacent line edges are merged into one maximal segment when they meet at a vertex
   used by exactly two line edges, are collinear (angle < ~0.06 degrees) and have the
   same adjacent-face normals (same crease).
4. Segments shorter than ``MIN_LENGTH_M`` = 0.1 m are dropped (cylinder cap facets,
   sub-pixel details).

Each line keeps the unit normals of its (up to two) adjacent faces (both rows equal for a
boundary edge) for exact back-face culling, and its object's instance id. Line ids are
``instance_id * LINE_ID_STRIDE + k`` with k the index of the line inside its object after
a canonical sort, so they are unique and stable for a given seed. Lines of dynamic
objects stay in the object frame (``World.lines_at`` moves them).
"""

from __future__ import annotations

import numpy as np
import trimesh

from .types import LineSet

CREASE_ANGLE_DEG = 30.0
MIN_LENGTH_M = 0.1
LINE_ID_STRIDE = 100_000
_COLLINEAR_TOL = 1e-6  # 1 - |cos| between edge directions
_NORMAL_TOL = 1e-6


def feature_edges(vertices: np.ndarray, faces: np.ndarray, angle_deg: float = CREASE_ANGLE_DEG, boundary: bool = True):
    """Crease and boundary edges: (merged vertices (V, 3), edges (E, 2), normals (E, 2, 3))."""
    mesh = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces, np.int64), process=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    fn = mesh.face_normals
    adj = mesh.face_adjacency
    crease = mesh.face_adjacency_angles > np.radians(angle_deg)
    edges = [mesh.face_adjacency_edges[crease]]
    normals = [np.stack([fn[adj[crease, 0]], fn[adj[crease, 1]]], axis=1)]
    if boundary:
        b = trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)
        f = mesh.edges_face[b]
        edges.append(mesh.edges_sorted[b])
        normals.append(np.stack([fn[f], fn[f]], axis=1))
    return np.asarray(mesh.vertices), np.concatenate(edges).astype(np.int64), np.concatenate(normals)


def _same_normals(a: np.ndarray, b: np.ndarray) -> bool:
    d0 = np.abs(a - b).max()
    d1 = np.abs(a - b[::-1]).max()
    return min(d0, d1) < _NORMAL_TOL


def merge_collinear(vertices: np.ndarray, edges: np.ndarray, normals: np.ndarray):
    """Chain collinear edges of the same crease into maximal segments: (S, 2, 3), (S, 2, 3)."""
    if len(edges) == 0:
        return np.zeros((0, 2, 3)), np.zeros((0, 2, 3))
    parent = np.arange(len(edges))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    order = np.argsort(edges.ravel(), kind="stable")
    verts_sorted = edges.ravel()[order]
    starts = np.flatnonzero(np.r_[True, verts_sorted[1:] != verts_sorted[:-1]])
    counts = np.diff(np.r_[starts, len(verts_sorted)])
    for s in starts[counts == 2]:
        e1, e2 = order[s] // 2, order[s + 1] // 2
        v = verts_sorted[s]
        o1 = edges[e1][edges[e1] != v]
        o2 = edges[e2][edges[e2] != v]
        if len(o1) != 1 or len(o2) != 1:
            continue
        d1 = vertices[o1[0]] - vertices[v]
        d2 = vertices[o2[0]] - vertices[v]
        c = np.dot(d1, d2) / (np.linalg.norm(d1) * np.linalg.norm(d2))
        if c < -1.0 + _COLLINEAR_TOL and _same_normals(normals[e1], normals[e2]):
            parent[find(e1)] = find(e2)
    roots = np.array([find(i) for i in range(len(edges))])
    segs, nrm = [], []
    for r in np.unique(roots):
        members = np.flatnonzero(roots == r)
        pts = vertices[np.unique(edges[members].ravel())]
        d = vertices[edges[r, 1]] - vertices[edges[r, 0]]
        d /= np.linalg.norm(d)
        t = (pts - pts[0]) @ d
        segs.append(np.stack([pts[np.argmin(t)], pts[np.argmax(t)]]))
        nrm.append(normals[r])
    return np.array(segs), np.array(nrm)


def mesh_lines(
    vertices: np.ndarray,
    faces: np.ndarray,
    angle_deg: float = CREASE_ANGLE_DEG,
    min_length: float = MIN_LENGTH_M,
    boundary: bool = True,
):
    """Lines of one mesh in canonical order: endpoints (L, 2, 3), normals (L, 2, 3)."""
    v, e, n = feature_edges(vertices, faces, angle_deg, boundary)
    segs, nrm = merge_collinear(v, e, n)
    if len(segs) == 0:
        return segs, nrm
    keep = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1) >= min_length
    segs, nrm = segs[keep], nrm[keep]
    # Canonical endpoint order (lexicographically smaller first), then a stable sort.
    a, b = segs[:, 0], segs[:, 1]
    less = (a[:, 0] < b[:, 0]) | (
        (a[:, 0] == b[:, 0]) & ((a[:, 1] < b[:, 1]) | ((a[:, 1] == b[:, 1]) & (a[:, 2] <= b[:, 2])))
    )
    segs = np.where(less[:, None, None], segs, segs[:, ::-1])
    key = np.round(segs.reshape(-1, 6), 6)
    order = np.lexsort(key.T[::-1])
    return segs[order], nrm[order]


def build_lineset(groups: list[tuple[int, list[tuple[np.ndarray, np.ndarray]], bool]]) -> LineSet:
    """Lines of all groups. Each group: (owner instance id, [(vertices, faces), ...], boundary)."""
    ids, eps, nrs, inst = [], [], [], []
    for owner, parts, boundary in groups:
        verts, faces, off = [], [], 0
        for v, f in parts:
            verts.append(v)
            faces.append(f + off)
            off += len(v)
        if off == 0:
            continue
        segs, nrm = mesh_lines(np.concatenate(verts), np.concatenate(faces), boundary=boundary)
        if len(segs) >= LINE_ID_STRIDE:
            raise ValueError(f"object {owner} has {len(segs)} lines, more than the id stride")
        ids.append(owner * LINE_ID_STRIDE + np.arange(len(segs), dtype=np.int64))
        eps.append(segs)
        nrs.append(nrm)
        inst.append(np.full(len(segs), owner, np.int64))
    if not ids:
        return LineSet.empty()
    return LineSet(
        np.concatenate(ids),
        np.concatenate(eps).reshape(-1, 2, 3),
        np.concatenate(nrs).reshape(-1, 2, 3),
        np.concatenate(inst),
    )
