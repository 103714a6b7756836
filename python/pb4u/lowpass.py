"""The long-range part of a garment's displacement: a low-pass filter of physical length ℓ.

    S_ℓ d = (M + ℓ² K)⁻¹ M d

with M the lumped vertex areas and K the cotangent stiffness of the rest mesh (Σ over edges of
½(cot α + cot β)(d_i − d_j)²), both of the rest shape. S_ℓ keeps a uniform displacement exactly
(K·1 = 0) and damps a mode of wavelength λ by 1 / (1 + (2πℓ/λ)²), whatever the mesh's resolution:
ℓ is in metres, not in hops. It is a screened Poisson smoothing, self-adjoint in the M inner product.

Why it is here: block descent removes short-range strain in a few sweeps and long-range modes
(a hanging garment's sag, a slide down the body) only slowly. A start whose long-range part is right
is what the sweeps cannot make themselves: from the optimum's own displacement low-passed at
ℓ = 5 cm, 20 sweeps end 9× closer to the optimum than from the inertial prediction on the project
t-shirt at Lv1 (docs/LOWPASS_PROBE.md). The training's `--lowpass-length` scores the network on
S_ℓ(x_pred − x_target) only, and tools/lowpass_probe.py measures such a start.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl
import torch


def cotangent_stiffness(rest: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """(V×V) K = Σ_faces ½ cot(angle opposite each edge) (e_i − e_j)(e_i − e_j)ᵀ of the rest mesh.
    A degenerate face (no area) adds nothing."""
    p = np.asarray(rest, np.float64)
    f = np.asarray(faces, np.int64)
    rows, cols, vals = [], [], []
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        u, w = p[f[:, a]] - p[f[:, c]], p[f[:, b]] - p[f[:, c]]
        twice_area = np.linalg.norm(np.cross(u, w), axis=1)
        cot = np.divide(np.einsum("ij,ij->i", u, w), twice_area, out=np.zeros(len(f)), where=twice_area > 0)
        weight = 0.5 * cot
        rows += [f[:, a], f[:, b], f[:, a], f[:, b]]
        cols += [f[:, b], f[:, a], f[:, a], f[:, b]]
        vals += [-weight, -weight, weight, weight]
    n = len(p)
    return sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()


class LowPass:
    """S_ℓ of one garment's rest mesh (a GarmentGraph: its rest shape, faces and lumped vertex
    areas), factorised once; `apply` filters (V×3) arrays, `torch` tensors with their gradient
    (S_ℓ's adjoint, M⁻¹ S_ℓᵀ M = S_ℓ in the M inner product, is applied backwards)."""

    def __init__(self, graph, length: float):
        if not length > 0:
            raise ValueError(f"the low-pass length must be positive, not {length}")
        self.length = float(length)
        area = graph.vertex_area.double().numpy()
        # a vertex in no face of area keeps its own displacement (its row of A is 1, its stiffness 0)
        self.area = np.where(area > 0, area, 1.0)
        rest, faces = graph.rest.double().numpy(), graph.faces.numpy()
        a = sp.diags(self.area) + (length * length) * cotangent_stiffness(rest, faces)
        self._solve = spl.factorized(a.tocsc())

    def apply(self, d: np.ndarray) -> np.ndarray:
        """S_ℓ d for a (V×3) displacement."""
        d = np.asarray(d, np.float64)
        rhs = self.area[:, None] * d
        return np.stack([self._solve(np.ascontiguousarray(rhs[:, j])) for j in range(d.shape[1])], 1)

    def adjoint(self, g: np.ndarray) -> np.ndarray:
        """S_ℓᵀ g = M A⁻¹ g (A symmetric): the gradient of a function of S_ℓ d with respect to d."""
        g = np.asarray(g, np.float64)
        out = np.stack([self._solve(np.ascontiguousarray(g[:, j])) for j in range(g.shape[1])], 1)
        return self.area[:, None] * out

    def torch(self, d: torch.Tensor) -> torch.Tensor:
        return _Filter.apply(d, self)


class _Filter(torch.autograd.Function):
    @staticmethod
    def forward(ctx, d, lowpass):  # noqa: D401 (torch's signature)
        ctx.lowpass = lowpass
        return torch.as_tensor(lowpass.apply(d.detach().cpu().numpy()), dtype=d.dtype)

    @staticmethod
    def backward(ctx, grad):
        return torch.as_tensor(ctx.lowpass.adjoint(grad.detach().cpu().numpy()), dtype=grad.dtype), None
