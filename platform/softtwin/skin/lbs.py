"""Linear blend skinning, precomputed so that a frame is one dense matrix product.

For vertex ``v`` with rest position ``r`` (homogeneous ``[r, 1]``), influences ``(j_k, w_k)`` and
bone matrices ``M_b = pose_b @ inverse_bind_b`` (4 x 4)::

    v' = sum_k w_k * M_{j_k}[:3, :] @ [r, 1]
       = sum_b sum_i A[v, 4 b + i] * M_b[:3, i]       with A[v, 4 b + i] = (sum_{k: j_k = b} w_k) * [r, 1]_i

so with ``A`` (N, 4B) computed once from the rig and ``G`` (4B, 3), ``G[4 b + i] = M_b[:3, i]``,
built from the B bone poses each frame, the deformed mesh is ``A @ G``: one float32 GEMM
(``method="dense"``), whose cost depends on N and B but not on the influences per vertex.

The product is memory bound (A is 16 B bytes per vertex), and most of A is zeros: a vertex uses at
most 4 of the B bones. ``method="blocks"`` keeps only the columns that each run of consecutive
vertices uses: the vertex range is cut into runs whose union of bones is small, and each run is
its own dense product ``A_r (n_r, 4 b_r) @ G[cols_r]`` written straight into its slice of the
output. On a mesh whose vertex order follows the actuator (the procedural one: rings along x)
that is ~13 products of 4-16 columns instead of 28 columns, 2-4 times less memory traffic. The
default ``method="auto"`` takes the blocks when they need at most 60 % of the dense A and come in
few enough runs, else the dense product; both give the same result to float32 rounding.

``LinearBlendSkinning.deform_gather`` is the textbook per-influence loop (gather the bone matrix of
every influence, multiply, accumulate), kept as a reference and for the benchmark.
"""

from __future__ import annotations

import contextlib
import ctypes
import threading

import numpy as np

from softtwin.shape.armature import pose_matrices
from softtwin.skin.rig import MAX_INFLUENCES, Rig

METHODS = ("auto", "dense", "blocks")


_BLAS_LOCK = threading.Lock()
_BLAS = None


def _blas_thread_api():
    """(get, set) of the OpenBLAS thread count numpy is linked with, or None (other BLAS)."""
    global _BLAS
    if _BLAS is None:
        _BLAS = ()
        try:
            with open("/proc/self/maps") as maps:
                libs = sorted({line.split()[-1] for line in maps if "openblas" in line and ".so" in line})
            for path in libs:
                lib = ctypes.CDLL(path)
                for get, set_ in (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                                  ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
                                  ("openblas_get_num_threads", "openblas_set_num_threads")):
                    if hasattr(lib, get) and hasattr(lib, set_):
                        g, s = getattr(lib, get), getattr(lib, set_)
                        g.restype = ctypes.c_int
                        s.argtypes = [ctypes.c_int]
                        _BLAS = (g, s)
                        return _BLAS
        except OSError:
            pass
    return _BLAS or None


def set_blas_threads(n: int) -> bool:
    """Set numpy's OpenBLAS thread count for the whole process, once (e.g. when a stage process
    starts; ``OPENBLAS_NUM_THREADS=1`` in its environment does the same). False if numpy is not
    linked with OpenBLAS."""
    api = _blas_thread_api()
    if api is None:
        return False
    with _BLAS_LOCK:
        api[1](int(n))
    return True


@contextlib.contextmanager
def blas_threads(n: int | None):
    """Run the block with OpenBLAS limited to ``n`` threads (a no-op for None or another BLAS).

    The setting is process-wide while the block runs, and OpenBLAS does not guard a change of its
    thread count against BLAS calls running in other threads: use it where the skin core is the
    only numpy user of its process (a stage process), or call ``set_blas_threads`` once. One
    thread is the robust choice when other busy threads or processes share the cores: a 2-thread
    GEMM whose second thread is descheduled waits for it (1 M vertices, dense: 15 ms with one
    thread against 25-220 ms with two on a loaded 2-core machine)."""
    api = _blas_thread_api() if n else None
    if api is None:
        yield
        return
    get, set_ = api
    with _BLAS_LOCK:
        before = get()
        set_(int(n))
        try:
            yield
        finally:
            set_(before)


def _runs(bone_sets: np.ndarray, min_run: int, max_bones: int) -> list[tuple[int, int, np.ndarray]]:
    """Cut the vertex range into runs ``(start, end, bones)``: consecutive vertices with the same
    bone set, short runs merged into a neighbour while the union stays within ``max_bones``."""
    n = bone_sets.shape[0]
    change = np.flatnonzero((bone_sets[1:] != bone_sets[:-1]).any(axis=1)) + 1
    bounds = np.concatenate(([0], change, [n]))
    runs = [[int(a), int(b), bone_sets[a]] for a, b in zip(bounds[:-1], bounds[1:])]
    merged: list[list] = []
    for run in runs:
        if merged:
            prev = merged[-1]
            union = prev[2] | run[2]
            short = (run[1] - run[0] < min_run) or (prev[1] - prev[0] < min_run)
            if short and int(union.sum()) <= max_bones:
                prev[1], prev[2] = run[1], union
                continue
        merged.append(run)
    return [(a, b, np.flatnonzero(m)) for a, b, m in merged]


class LinearBlendSkinning:
    """The skin stage's pure core: bone poses -> deformed vertices (N, 3) float32, mm.

    ``method``: ``"auto"``, ``"dense"`` or ``"blocks"`` (see the module docstring);
    ``chunked`` (default: when ``threads`` is None): single-threaded row slices;
    ``threads``: run whole products with that many BLAS threads (see ``blas_threads``)."""

    def __init__(self, rig: Rig, dtype=np.float32, threads: int | None = None, method: str = "auto",
                 min_run: int = 1024, chunked: bool | None = None) -> None:
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}")
        self.rig = rig
        self.threads = threads
        self.chunked = (threads is None) if chunked is None else bool(chunked)
        self.dtype = np.dtype(dtype)
        n, b = rig.n_vertices, rig.n_bones
        rest_h = np.ones((n, 4), dtype=np.float64)
        rest_h[:, :3] = rig.rest_positions_mm
        # per vertex and bone the summed weight (a joint can appear twice in a malformed rig)
        wb = np.zeros((n, b), dtype=np.float64)
        rows = np.repeat(np.arange(n), MAX_INFLUENCES)
        np.add.at(wb, (rows, rig.joints.astype(np.intp).ravel()), rig.weights.astype(np.float64).ravel())
        self._inverse_bind = np.asarray(rig.inverse_bind, dtype=np.float64)
        self._g = np.empty((4 * b, 3), dtype=self.dtype)
        self._rest_h = rest_h.astype(self.dtype)
        self._joints = rig.joints.astype(np.intp)
        self._weights = rig.weights.astype(self.dtype)
        self._blocks = None
        self._a = None
        if method in ("auto", "blocks") and n:
            runs = _runs(wb > 0.0, min_run, max(MAX_INFLUENCES, min(b, 2 * MAX_INFLUENCES)))
            cells = sum((e - s) * len(bones) for s, e, bones in runs)
            if method == "blocks" or (cells <= 0.6 * n * b and len(runs) <= max(8, n // 2000)):
                self._blocks = []
                for start, end, bones in runs:
                    cols = (4 * bones[:, None] + np.arange(4)).ravel()
                    a = (wb[start:end, bones][:, :, None] * rest_h[start:end, None, :]).reshape(end - start, -1)
                    self._blocks.append((start, end, cols, np.ascontiguousarray(a, dtype=self.dtype)))
        if self._blocks is None:
            self._a = (wb[:, :, None] * rest_h[:, None, :]).reshape(n, 4 * b).astype(self.dtype)
        self.method = "dense" if self._blocks is None else "blocks"
        # the products as (start, end, columns or None, A rows); chunked: row slices small enough
        # that OpenBLAS computes each on the calling thread (rows * columns * 3 < 2^18)
        parts = ([(0, n, None, self._a)] if self._blocks is None else list(self._blocks)) if n else []
        self._parts = []
        for start, end, cols, a in parts:
            step = max(512, (1 << 18) // (3 * a.shape[1])) if self.chunked else max(end - start, 1)
            for lo in range(start, end, step):
                hi = min(lo + step, end)
                self._parts.append((lo, hi, cols, a[lo - start:hi - start]))

    @property
    def n_vertices(self) -> int:
        return self.rig.n_vertices

    @property
    def n_blocks(self) -> int:
        return 1 if self._blocks is None else len(self._blocks)

    def bone_matrix_stack(self, pose) -> np.ndarray:
        """``G`` (4B, 3) of bone poses ``pose`` (B, 4, 4), bone -> base frame, mm."""
        m = np.matmul(np.asarray(pose, dtype=np.float64), self._inverse_bind)     # (B, 4, 4)
        g = self._g
        g[:] = m[:, :3, :].transpose(0, 2, 1).reshape(-1, 3)
        return g

    def _product(self, g: np.ndarray, out: np.ndarray | None) -> np.ndarray:
        if out is None:
            out = np.empty((self.n_vertices, 3), dtype=self.dtype)
        for start, end, cols, a in self._parts:
            np.matmul(a, g if cols is None else g[cols], out=out[start:end])
        return out

    def deform(self, pose, out: np.ndarray | None = None) -> np.ndarray:
        """Deformed vertices (N, 3) for bone poses ``pose`` (B, 4, 4); ``out`` reuses a buffer
        (C-contiguous float32 (N, 3))."""
        g = self.bone_matrix_stack(pose)
        if self.threads:
            with blas_threads(self.threads):
                return self._product(g, out)
        return self._product(g, out)

    def deform_pose(self, positions_mm, quaternions_xyzw, out: np.ndarray | None = None) -> np.ndarray:
        """Deformed vertices for bone origins (B, 3) and quaternions (B, 4) (x, y, z, w), as a
        ``ShapeResult`` gives them."""
        return self.deform(pose_matrices(positions_mm, quaternions_xyzw), out=out)

    def deform_gather(self, pose, influences: int = MAX_INFLUENCES) -> np.ndarray:
        """Reference: the per-influence loop over the first ``influences`` columns."""
        m = np.matmul(np.asarray(pose, dtype=np.float64), self._inverse_bind)[:, :3, :].astype(self.dtype)
        out = np.zeros((self.n_vertices, 3), dtype=self.dtype)
        for k in range(influences):
            mk = m[self._joints[:, k]]                                   # (N, 3, 4)
            out += self._weights[:, k, None] * np.einsum("nij,nj->ni", mk, self._rest_h)
        return out


SkinCore = LinearBlendSkinning
