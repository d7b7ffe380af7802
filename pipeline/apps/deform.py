"""Curve-handle deformation (paper supplement, "Curve-Based Shape Deformation").

Every mesh vertex ``v`` gets weights to the points ``p_j`` sampled on all curves (``samples_per_curve``
per curve, uniform in t), a softmax over its ``top_k`` nearest points::

    w_vj = exp(-|v - p_j|^2 / tau) / sum_{j' in topk(v)} exp(-|v - p_j'|^2 / tau)

An edit moves control points (or applies a 4x4 transform to a curve, i.e. to its control points);
the sampled points move with their curve (``p_j = sum_k B_k(t_j) P_k``, linear in the control points)
and each vertex moves by the weighted sum of its points' displacements. No smoothing is applied. The
weights sum to 1, so moving every curve by one vector moves every vertex by it, and a vertex none of
whose top-k points lies on an edited curve does not move at all.

Everything here is in the normalised frame (``tau`` in squared normalised units); the edit files and
the written meshes are in original mesh coordinates (``original = normalised * scale + center``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..checks import check_shape
from ..io.atomic import atomic_write_bytes, atomic_write_text
from .settings import DeformConfig

__all__ = ["Skinning", "curve_basis", "write_deformed_obj"]


def curve_basis(samples: int) -> np.ndarray:
    """(S, 4) cubic Bernstein basis at ``S`` uniform parameters t in [0, 1] (float64)."""
    t = np.linspace(0.0, 1.0, int(samples))
    s = 1.0 - t
    return np.stack([s ** 3, 3 * s * s * t, 3 * s * t * t, t ** 3], axis=1)


@dataclass
class Skinning:
    """Skinning weights of ``V`` vertices to the ``N * S`` points sampled on ``N`` rest curves.

    Attributes:
        vertices: (V, 3) rest vertices, float64, normalised frame.
        curves: (N, 4, 3) rest control points, float64, normalised frame.
        basis: (S, 4) Bernstein basis of the sample parameters.
        index: (V, k) indices of each vertex's points into the (N * S) samples (curve-major).
        weight: (V, k) softmax weights, each row sums to 1.
    """

    vertices: np.ndarray
    curves: np.ndarray
    basis: np.ndarray
    index: np.ndarray
    weight: np.ndarray

    @classmethod
    def build(cls, vertices: np.ndarray, curves: np.ndarray, settings: DeformConfig | None = None) -> "Skinning":
        """Precompute the weights (k-d tree query of the top-k nearest sampled points per vertex).

        Args:
            vertices: (V, 3) normalised frame.
            curves: (N, 4, 3) rest curves, normalised frame, N >= 1.
            settings: tau, top_k, samples_per_curve (defaults: :class:`DeformConfig`).
        """
        from scipy.spatial import cKDTree

        st = (settings or DeformConfig()).validate()
        check_shape(vertices, ["V", "3"], "vertices")
        check_shape(curves, ["N", "4", "3"], "curves", min_len=1)
        V = np.asarray(vertices, dtype=np.float64)
        C = np.asarray(curves, dtype=np.float64)
        B = curve_basis(st.samples_per_curve)
        P = np.einsum("sk,nkd->nsd", B, C).reshape(-1, 3)
        k = min(int(st.top_k), len(P))
        d, idx = cKDTree(P).query(V, k=k)
        d, idx = d.reshape(len(V), k), idx.reshape(len(V), k)
        logits = -(d * d) / float(st.tau)
        logits -= logits.max(axis=1, keepdims=True)
        w = np.exp(logits)
        w /= w.sum(axis=1, keepdims=True)
        return cls(vertices=V, curves=C.copy(), basis=B, index=idx.astype(np.int64), weight=w)

    @property
    def samples(self) -> int:
        return len(self.basis)

    def points(self, curves: np.ndarray | None = None) -> np.ndarray:
        """(N * S, 3) sampled points of ``curves`` (default: the rest curves)."""
        C = self.curves if curves is None else np.asarray(curves, dtype=np.float64)
        return np.einsum("sk,nkd->nsd", self.basis, C).reshape(-1, 3)

    def matrix(self):
        """The weights as a sparse (V, N * S) CSR matrix."""
        from scipy.sparse import csr_matrix

        V, k = self.index.shape
        rows = np.repeat(np.arange(V), k)
        return csr_matrix((self.weight.ravel(), (rows, self.index.ravel())), shape=(V, len(self.curves) * self.samples))

    def deform(self, curves: np.ndarray) -> np.ndarray:
        """(V, 3) vertices for edited ``curves`` (N, 4, 3): rest + sum_j w_vj (p_j' - p_j)."""
        check_shape(curves, [str(len(self.curves)), "4", "3"], "curves")
        dp = self.points(np.asarray(curves, dtype=np.float64) - self.curves)  # the basis is linear
        return self.vertices + np.einsum("vk,vkd->vd", self.weight, dp[self.index])

    def session(self) -> "DeformSession":
        """An interactive session: edits of one curve at a time update only the vertices it moves."""
        return DeformSession(self)


class DeformSession:
    """Incremental deformation for interactive editing (what the viewer does in JavaScript).

    ``set_curve(c, control_points)`` moves curve ``c`` and updates the vertices that have weight on its
    points only (precomputed per curve), so an update costs O(vertices near the curve).
    """

    def __init__(self, skin: Skinning) -> None:
        from scipy.sparse import csc_matrix

        self.skin = skin
        self.curves = skin.curves.copy()
        self.vertices = skin.vertices.copy()
        W = csc_matrix(skin.matrix())
        S = skin.samples
        self._blocks = []
        for c in range(len(skin.curves)):
            sub = W[:, c * S:(c + 1) * S].tocsr()
            rows = np.unique(sub.nonzero()[0])
            self._blocks.append((rows, sub[rows]))

    def set_curve(self, curve: int, control_points: np.ndarray) -> np.ndarray:
        """Move curve ``curve`` to ``control_points`` (4, 3), normalised frame; returns the (V, 3) vertices."""
        cp = np.asarray(control_points, dtype=np.float64).reshape(4, 3)
        delta = self.skin.basis @ (cp - self.curves[curve])
        rows, sub = self._blocks[curve]
        if len(rows):
            self.vertices[rows] += sub @ delta
        self.curves[curve] = cp
        return self.vertices


def write_deformed_obj(out_dir: Path, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None,
                       texture: Path | None, name: str = "deformed") -> Path:
    """Write ``<name>.obj`` (+ ``.mtl`` and ``texture.png`` when textured) into ``out_dir``.

    Args:
        vertices: (V, 3) original mesh coordinates.
        faces: (F, 3) vertex indices (0-based).
        uv: (V, 2) per-vertex UVs or None.
        texture: the texture image (copied next to the OBJ) or None.
    """
    import io

    check_shape(vertices, ["V", "3"], "vertices")
    check_shape(faces, ["F", "3"], "faces")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    textured = uv is not None and texture is not None and Path(texture).is_file()
    buf = io.StringIO()
    buf.write("# WIR3D curve-handle deformation, original mesh coordinates\n")
    if textured:
        buf.write(f"mtllib {name}.mtl\nusemtl material0\n")
    np.savetxt(buf, np.asarray(vertices, np.float64), fmt="v %.9g %.9g %.9g")
    f1 = np.asarray(faces, np.int64) + 1
    if uv is not None:
        check_shape(uv, [str(len(vertices)), "2"], "uv")
        np.savetxt(buf, np.asarray(uv, np.float64), fmt="vt %.9g %.9g")
        np.savetxt(buf, np.repeat(f1, 2, axis=1), fmt="f %d/%d %d/%d %d/%d")
    else:
        np.savetxt(buf, f1, fmt="f %d %d %d")
    if textured:
        atomic_write_bytes(out_dir / "texture.png", Path(texture).read_bytes())
        atomic_write_text(out_dir / f"{name}.mtl",
                          "newmtl material0\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd texture.png\n")
    path = out_dir / f"{name}.obj"
    atomic_write_text(path, buf.getvalue())
    return path

