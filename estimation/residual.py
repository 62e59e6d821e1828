"""Online ridge least-squares residual estimator over a sliding window (report §2.3, Sun et al. 2021).

Each sample holds the SRBD state ``x`` (12), stance foot ``r`` (3), input ``u = [f, tau_yz]`` (5), the
measured ``xdot`` (12) and the nominal affine model ``(A, B, b)`` of the active stance mode (12x15, 12x5, 12).
The label is ``y = xdot - (A [x; r] + B u + b)``, the features ``z = [x, r, u, 1]`` (21). The estimator solves
the weighted ridge problem over the last ``window`` samples::

    min_W  sum_i w_i ||y_i - W z_i||^2 + ridge * ||W||_F^2,      W = [A_hat, B_hat, b_hat]  (12x21)

"dense": every entry of ``W`` is free. "sparse": each block row (p, theta, pdot, omega) is regressed only on
the feature blocks that are structurally non-zero in that row of the nominal model (:data:`SPARSE_PATTERN`),
so structural zeros of ``W`` are exactly zero.

Implementation. Samples live in a circular buffer (nothing is shifted). The normal equations ``G = sum w z z^T
+ ridge I`` (21x21) and ``H = sum w z y^T`` (21x12) are kept in one 33x21 array ``M = [G; H^T]``, updated per
sample by two in-place BLAS rank-1 updates (``dger``: add the new sample, remove the one leaving): O(d^2),
independent of the window. Round-off from the removals cannot accumulate: a second accumulator sums (additions
only, a chunk of samples at a time) the samples since its last restart, and when it holds exactly the window
it replaces ``M`` (default, no latency spike); with ``refactor_every=k``, ``M`` is instead recomputed from the
buffer every ``k`` samples. A removal that would cancel most of ``M`` (a huge sample leaving) triggers an
immediate recomputation. ``estimate()`` solves lazily (only after a change) by a Cholesky factorisation and
solve, LAPACK ``dposv`` (= potrf + potrs, the routines behind ``scipy.linalg.cho_factor/cho_solve``) called
directly, in place, to skip the wrappers' checks and copies. The sparse problem's four block-row systems are
solved as one block-diagonal system, which is exactly equivalent (the factor's off-diagonal blocks are zero).

Impacts: ``mark_impact()`` (call it when touchdown is detected) multiplies the weights of the samples in a
window around the impact by ``impact_weight`` ("downweight") or by 0 ("skip": the samples keep their slot, so
the window still spans the same time, they just do not count).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import blas, lapack

NX, NR, NU = 12, 3, 5
NXR = NX + NR  # columns of A
NZ = NX + NR + NU + 1  # features [x, r, u, 1]
NY = NX  # labels
NV = NZ + NY  # augmented sample [z, y]

STRUCTURES = ("dense", "sparse")
IMPACT_HANDLING = ("none", "downweight", "skip")

# Feature indices of z = [p, theta, pdot, omega, r, f, tau_yz, 1].
FEATURE_SLICES = {
    "p": slice(0, 3),
    "theta": slice(3, 6),
    "pdot": slice(6, 9),
    "omega": slice(9, 12),
    "r": slice(12, 15),
    "f": slice(15, 18),
    "tau": slice(18, 20),
    "1": slice(20, 21),
}
ROW_SLICES = {"p": slice(0, 3), "theta": slice(3, 6), "pdot": slice(6, 9), "omega": slice(9, 12)}
# DESIGN §3: structural (not numerical) non-zero feature blocks of each block row of [A, B_s, b_s].
SPARSE_BLOCKS = {
    "p": ("pdot",),
    "theta": ("omega",),
    "pdot": ("f", "1"),
    "omega": ("p", "r", "f", "tau", "1"),
}


def _pattern(structure: str) -> np.ndarray:
    if structure == "dense":
        return np.ones((NY, NZ), dtype=bool)
    mask = np.zeros((NY, NZ), dtype=bool)
    for row, blocks in SPARSE_BLOCKS.items():
        for blk in blocks:
            mask[ROW_SLICES[row], FEATURE_SLICES[blk]] = True
    return mask


SPARSE_PATTERN = _pattern("sparse")
SPARSE_PATTERN.flags.writeable = False


def sparsity_pattern(structure: str) -> np.ndarray:
    """Boolean (12, 21) mask of the free entries of ``[A_hat, B_hat, b_hat]`` for ``structure``."""
    _check_choice("structure", structure, STRUCTURES)
    mask = _pattern(structure)
    mask.flags.writeable = False
    return mask


def _check_choice(name: str, value, allowed) -> None:
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not allowed; choose one of {', '.join(map(repr, allowed))}")


@dataclass(frozen=True)
class ResidualEstimatorConfig:
    """Settings of :class:`ResidualEstimator` (validated on construction).

    structure: "dense" or "sparse". window: number of samples N (2 kHz samples in the report, N = 140).
    ridge: lambda >= 0 added to every diagonal entry of the normal equations (all 21 features).
    refactor_every: None for the rolling exact restart every ``window`` samples (constant cost), or a positive
    int k to recompute the normal equations from the buffer every k samples (O(N d^2) each time).
    impact_handling: "none", "downweight" or "skip"; impact_window: (samples before, samples after) the
    sample at which ``mark_impact()`` is called; impact_weight in [0, 1] multiplies those samples' weights
    ("skip" uses 0). drift_ratio: a removal whose weighted squared norm exceeds this many times what remains
    triggers an exact recomputation.
    """

    structure: str = "dense"
    window: int = 140
    ridge: float = 0.2
    refactor_every: int | None = None
    impact_handling: str = "none"
    impact_window: tuple[int, int] = (4, 40)
    impact_weight: float = 0.1
    drift_ratio: float = 1e6

    def __post_init__(self):
        _check_choice("structure", self.structure, STRUCTURES)
        _check_choice("impact_handling", self.impact_handling, IMPACT_HANDLING)
        if isinstance(self.window, bool) or not isinstance(self.window, int | np.integer) or self.window < 1:
            raise ValueError(f"window must be a positive integer, got {self.window!r}")
        if not (isinstance(self.ridge, int | float | np.floating) and math.isfinite(self.ridge)
                and self.ridge >= 0):
            raise ValueError(f"ridge must be a finite number >= 0, got {self.ridge!r}")
        if self.refactor_every is not None and (
            isinstance(self.refactor_every, bool)
            or not isinstance(self.refactor_every, int | np.integer)
            or self.refactor_every < 1
        ):
            raise ValueError(f"refactor_every must be None or a positive integer, got {self.refactor_every!r}"
                             )
        iw = tuple(self.impact_window)
        if len(iw) != 2 or any(isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 0
                               for k in iw):
            raise ValueError(
                f"impact_window must be two integers >= 0 (before, after), got {self.impact_window!r}")
        object.__setattr__(self, "impact_window", (int(iw[0]), int(iw[1])))
        if not (isinstance(self.impact_weight, int | float | np.floating) and 0 <= self.impact_weight <= 1):
            raise ValueError(f"impact_weight must be in [0, 1], got {self.impact_weight!r}")
        if not (isinstance(self.drift_ratio, int | float) and self.drift_ratio > 1):
            raise ValueError(f"drift_ratio must be a number > 1, got {self.drift_ratio!r}")


_posv = lapack.get_lapack_funcs("posv", dtype=np.float64)
_ger = blas.get_blas_funcs("ger", dtype=np.float64)


_F64 = np.dtype(np.float64)
_REAL = (int, float, np.integer, np.floating)


def _chk(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a real array of ``shape`` (no copy for float64 arrays) or ValueError."""
    if type(value) is np.ndarray and value.dtype is _F64 and value.shape == shape:
        return value  # fast path
    value = np.asarray(value)
    if value.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be real numbers, got dtype {value.dtype}")
    value = value.astype(np.float64)
    if value.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
    return value


class ResidualEstimator:
    """Sliding-window ridge estimate of the residual ``(A_hat, B_hat, b_hat)`` of an affine SRBD model.

    ``add(x, r, u, xdot, A, B, b, weight=1.0)`` stores a sample; ``estimate()`` returns read-only arrays
    ``A_hat`` (12x15), ``B_hat`` (12x5), ``b_hat`` (12) such that ``xdot ~ (A + A_hat)[x; r] + (B + B_hat) u +
    b + b_hat``; ``predict`` evaluates that. ``count`` / ``len()`` is the number of samples held (<= window);
    the estimate is defined (zero residual with ridge > 0) from the first sample on.
    """

    def __init__(self, structure: str = "dense", window: int = 140, ridge: float = 0.2,
                 refactor_every: int | None = None, impact_handling: str = "none",
                 impact_window: tuple[int, int] = (4, 40), impact_weight: float = 0.1,
                 drift_ratio: float = 1e6):
        self.config = ResidualEstimatorConfig(
            structure=structure, window=int(window) if isinstance(window, np.integer) else window,
            ridge=ridge, refactor_every=refactor_every, impact_handling=impact_handling,
            impact_window=impact_window, impact_weight=impact_weight, drift_ratio=drift_ratio)
        self._setup()

    @classmethod
    def from_config(cls, config: ResidualEstimatorConfig) -> ResidualEstimator:
        self = cls.__new__(cls)
        if not isinstance(config, ResidualEstimatorConfig):
            raise ValueError(f"config must be a ResidualEstimatorConfig, got {type(config).__name__}")
        self.config = config
        self._setup()
        return self

    # ------------------------------------------------------------------ setup
    def _setup(self) -> None:
        cfg = self.config
        n = cfg.window
        self.pattern = sparsity_pattern(cfg.structure)
        # circular buffer of augmented samples v = [z, y], their weights and weighted squared norms w |v|^2
        self._V = np.zeros((n, NV))
        self._w = np.zeros(n)
        self._s = np.zeros(n)
        # normal equations M = sum w v z^T + ridge [I; 0] (33 x 21): rows 0..20 are G, rows 21..32 are H^T.
        # Padded flat storage so that index gathers can read a structural zero.
        self._Mflat = np.zeros(NV * NZ + 1)
        self._M = self._Mflat[:-1].reshape(NV, NZ)
        self._F = np.zeros((NV, NZ))  # rolling accumulator: additions only, restarted every window
        self._chunk = min(16, n)
        self._ridge_diag = (np.arange(NZ), np.arange(NZ))
        self._MT = self._M.T  # F-ordered 21 x 33 view: BLAS ger updates it in place
        # scratch: v = [z, y] (33) and nom = [A, B, b] (12 x 21), contiguous so that one isfinite() covers
        # every input of add()
        self._buf = np.zeros(NV + NY * NZ)
        self._v = self._buf[:NV]
        self._z = self._v[:NZ]
        self._vx, self._vr, self._vu = self._z[0:NX], self._z[NX:NXR], self._z[NXR:NZ - 1]
        self._vy = self._v[NZ:]
        self._nom = self._buf[NV:].reshape(NY, NZ)
        self._nA, self._nB, self._nb = self._nom[:, :NXR], self._nom[:, NXR:NZ - 1], self._nom[:, NZ - 1]
        self._nz = np.empty(NY)
        self._T = np.empty((NV, NZ))
        self._build_solver_indices()
        self.reset()

    def _build_solver_indices(self) -> None:
        """Group label rows with identical feature sets into blocks, solved as one block-diagonal system."""
        groups: dict[tuple[int, ...], list[int]] = {}
        for i in range(NY):
            groups.setdefault(tuple(int(f) for f in np.flatnonzero(self.pattern[i])), []).append(i)
        feats: list[int] = []
        owner: list[int] = []  # unknown a of the system -> feature index, block id
        for k, fs in enumerate(groups):
            feats += list(fs)
            owner += [k] * len(fs)
        d = len(feats)
        rows_of = list(groups.values())
        zero_m = NV * NZ  # the padded zero of _Mflat
        idx_k = np.full((d, d), zero_m, dtype=np.intp)
        idx_r = np.full((NY, d), zero_m, dtype=np.intp)  # transposed right-hand side (12 x d)
        for a in range(d):
            for c in range(d):
                if owner[a] == owner[c]:
                    idx_k[a, c] = feats[a] * NZ + feats[c]
            for j in rows_of[owner[a]]:
                idx_r[j, a] = (NZ + j) * NZ + feats[a]
        pos = {(owner[a], feats[a]): a for a in range(d)}
        idx_w = np.full((NY, NZ), d * d + NY * d, dtype=np.intp)  # -> the padded zero of _KR
        for k, rows in enumerate(rows_of):
            for j in rows:
                for f in np.flatnonzero(self.pattern[j]):
                    idx_w[j, f] = d * d + j * d + pos[(k, int(f))]
        self._dense = len(rows_of) == 1 and d == NZ
        self._d = d
        self._idx_kr = np.concatenate([idx_k.ravel(), idx_r.ravel()])
        self._idx_w = idx_w
        # one flat buffer [K (d x d) | RT (12 x d) | 0], filled by one gather (for dense it is M itself)
        self._KR = np.zeros(d * d + NY * d + 1)
        self._KR_body, self._M_body = self._KR[:-1], self._Mflat[:-1]
        self._K = self._KR[:d * d].reshape(d, d)
        self._KT = self._K.T  # symmetric: its F-ordered transpose is the same matrix
        self._RT = self._KR[d * d:-1].reshape(NY, d)
        self._RTT = self._RT.T  # F-ordered d x 12: right-hand side in, solution out (LAPACK in place)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget all samples (the estimate returns to zero)."""
        self._V[:] = 0.0
        self._w[:] = 0.0
        self._s[:] = 0.0
        self._buf[:] = 0.0
        self._z[NZ - 1] = 1.0  # the constant feature; add() never overwrites it
        self._M[:] = 0.0
        self._M[self._ridge_diag] = self.config.ridge
        self._F[:] = self._M
        self._fresh_start = 0  # sequence number of the first sample in F
        self._f_end = 0  # F holds the samples [_fresh_start, _f_end)
        self._n = 0  # samples added (the next sample's sequence number)
        self._count = 0
        self._scale = 0.0  # running sum of w |v|^2 over the held samples (drift trigger)
        self._since_refactor = 0
        self._impact_until = -1  # samples with sequence number < this are reweighted on add
        self._impacts: list[int] = []
        self._dirty = True
        self._cache = None

    _ARRAYS = ("_V", "_w", "_s", "_M", "_F")
    _SCALARS = ("_fresh_start", "_f_end", "_n", "_count", "_scale", "_since_refactor", "_impact_until")

    def __getstate__(self) -> dict:
        """Pickle/deepcopy support: the config and the data; the internal views are rebuilt on load."""
        state = {"config": self.config, "impacts": list(self._impacts)}
        state.update({k: getattr(self, k).copy() for k in self._ARRAYS})
        state.update({k: getattr(self, k) for k in self._SCALARS})
        return state

    def __setstate__(self, state: dict) -> None:
        self.config = state["config"]
        self._setup()
        for k in self._ARRAYS:
            getattr(self, k)[...] = state[k]
        for k in self._SCALARS:
            setattr(self, k, state[k])
        self._impacts = list(state["impacts"])
        self._dirty = True

    @property
    def count(self) -> int:
        """Number of samples held (<= window)."""
        return self._count

    def __len__(self) -> int:
        return self._count

    @property
    def window(self) -> int:
        return self.config.window

    @property
    def n_added(self) -> int:
        """Number of samples added since construction or the last reset()."""
        return self._n

    @property
    def is_full(self) -> bool:
        return self._count == self.config.window

    @property
    def impacts(self) -> tuple[int, ...]:
        """Sample numbers (add order) at which mark_impact() was called: the first post-impact sample."""
        return tuple(self._impacts)

    def window_samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the held samples, oldest first: features Z (count x 21), labels Y (count x 12), w."""
        order = np.arange(self._n - self._count, self._n) % self.config.window
        return self._V[order, :NZ].copy(), self._V[order, NZ:].copy(), self._w[order].copy()

    # ------------------------------------------------------------------ data
    def add(self, x, r, u, xdot, A, B, b, weight: float = 1.0, impact: bool = False) -> None:
        """Add one sample: state x (12), stance foot r (3), input u (5), measured xdot (12), nominal model
        A (12x15), B (12x5), b (12) of the active mode, weight >= 0 (weighted ridge). ``impact=True`` is
        ``mark_impact()`` just before this sample (it is the first sample after the touchdown).

        Raises ValueError on a wrong shape or a non-finite value; the estimator is then exactly unchanged.
        """
        self._fill_check(x, r, u, xdot, A, B, b, weight)
        if impact:
            self.mark_impact()
        self._push(float(weight))

    def _fill_check(self, x, r, u, xdot, A, B, b, weight) -> None:
        """Validate a sample into the scratch buffer (sample and label); touches no state. ValueError."""
        if not (isinstance(weight, _REAL) and 0.0 <= weight < math.inf):
            raise ValueError(f"weight must be a finite number >= 0, got {weight!r}")
        self._vx[...] = _chk("x", x, (NX,))
        self._vr[...] = _chk("r", r, (NR,))
        self._vu[...] = _chk("u", u, (NU,))
        self._nA[...] = _chk("A", A, (NY, NXR))
        self._nB[...] = _chk("B", B, (NY, NU))
        self._nb[...] = _chk("b", b, (NY,))
        np.dot(self._nom, self._z, out=self._nz)
        np.subtract(_chk("xdot", xdot, (NX,)), self._nz, out=self._vy)
        # a non-finite xdot shows up in the label, A, B, b in nom, x, r, u in z
        if not np.isfinite(self._buf).all():
            raise ValueError("non-finite value in x, r, u, xdot, A, B or b; sample rejected")

    def _push(self, weight: float) -> None:
        cfg = self.config
        seq = self._n
        if seq < self._impact_until:
            weight *= self._impact_factor()
        n = cfg.window
        slot = seq % n
        v, MT = self._v, self._MT
        s_new = weight * float(v.dot(v))
        full = self._count == n
        # M^T += w z v^T (BLAS dger, in place), then remove the oldest sample, which lives in the slot we
        # are about to overwrite
        if _ger(weight, self._z, v, a=MT, overwrite_a=1) is not MT:
            raise RuntimeError("BLAS ger did not update in place")
        if full:
            old, w_old = self._V[slot], float(self._w[slot])
            if w_old != 0.0:
                _ger(-w_old, old[:NZ], old, a=MT, overwrite_a=1)
            s_old = self._s[slot]
        else:
            s_old = 0.0
            self._count += 1
        self._scale += s_new - s_old
        refactor = full and s_old > cfg.drift_ratio * self._scale
        self._V[slot] = v
        self._w[slot] = weight
        self._s[slot] = s_new
        self._n = seq + 1
        self._dirty = True
        if cfg.refactor_every is None:
            self._roll(refactor)
        else:
            self._since_refactor += 1
            if refactor or self._since_refactor >= cfg.refactor_every:
                self.refactor()

    def _roll(self, refactor: bool) -> None:
        """Rolling exact restart: F sums (additions only) the samples since _fresh_start, a chunk at a time;
        when it covers exactly the window it replaces M. Amortised O(d^2) per sample, no latency spike."""
        n_new, window = self._n, self.config.window
        complete = n_new - self._fresh_start == window
        if complete or n_new - self._f_end >= self._chunk:
            slots = np.arange(self._f_end, n_new) % window
            Vc = self._V[slots]
            self._F += Vc.T @ (Vc[:, :NZ] * self._w[slots, None])
            self._f_end = n_new
        if complete:
            self._M[:] = self._F
            self._F[:] = 0.0
            self._F[self._ridge_diag] = self.config.ridge
            self._fresh_start = self._f_end = n_new
            self._scale = float(self._s.sum())
        elif refactor:
            self.refactor()

    def _impact_factor(self) -> float:
        return 0.0 if self.config.impact_handling == "skip" else self.config.impact_weight

    def refactor(self) -> None:
        """Recompute the normal equations exactly from the buffer (O(window * d^2))."""
        V, w = self._V, self._w
        np.dot(V.T, V[:, :NZ] * w[:, None], out=self._M)
        self._M[self._ridge_diag] += self.config.ridge
        self._scale = float(self._s.sum())
        self._since_refactor = 0
        self._dirty = True

    def mark_impact(self) -> None:
        """Declare a touchdown now (between the last added sample and the next one); call it from the
        controller when contact is detected.

        With impact_handling "downweight" ("skip"), the last ``impact_window[0]`` held samples and the next
        ``impact_window[1]`` added ones get their weight multiplied by ``impact_weight`` (by 0; they keep
        their slots, so the window still spans the same time). With "none" the call is only recorded
        (``impacts``). Overlapping impact windows reweight each sample once.
        Cost O(impact_window[0] * d^2).
        """
        cfg = self.config
        self._impacts.append(self._n)
        if cfg.impact_handling == "none":
            return
        factor = self._impact_factor()
        before, after = cfg.impact_window
        # samples before the previous impact's end were reweighted already (on add or by that call)
        first = max(self._n - min(before, self._count), self._impact_until)
        self._impact_until = max(self._impact_until, self._n + after)
        rolling = cfg.refactor_every is None
        T = self._T
        for seq in range(first, self._n):
            slot = seq % cfg.window
            w_old = self._w[slot]
            if w_old == 0.0 or factor == 1.0:
                continue
            v = self._V[slot]
            w_new = w_old * factor
            np.multiply(v[:, None], v[:NZ], out=T)
            T *= w_new - w_old
            np.add(self._M, T, out=self._M)
            if rolling and self._fresh_start <= seq < self._f_end:
                np.add(self._F, T, out=self._F)
            self._scale += (factor - 1.0) * self._s[slot]
            self._s[slot] *= factor
            self._w[slot] = w_new
            self._dirty = True

    # ------------------------------------------------------------------ solve
    def _gather(self) -> None:
        """Fill [K | RT] from M: for dense a plain copy (M = [G; H^T] has that layout), else one gather."""
        if self._dense:
            self._KR_body[...] = self._M_body
        else:
            np.take(self._Mflat, self._idx_kr, out=self._KR_body, mode="clip")

    def _solve(self) -> np.ndarray:
        self._gather()
        # Cholesky factorisation and solve in one LAPACK call (dposv = potrf + potrs), in place
        _, x, info = _posv(self._KT, self._RTT, lower=0, overwrite_a=1, overwrite_b=1)
        if info != 0:  # only with ridge ~ 0 and unexciting data: minimum-norm least squares instead
            self._gather()
            x = np.linalg.lstsq(self._K, self._RTT, rcond=None)[0]
        if x is not self._RTT:
            self._RTT[...] = x
        W = self._RT.copy() if self._dense else np.take(self._KR, self._idx_w)
        W.flags.writeable = False
        return W

    def coefficients(self) -> np.ndarray:
        """Read-only (12, 21) ``[A_hat, B_hat, b_hat]`` (solved lazily, cached until the next change)."""
        if self._dirty:
            self._cache = self._solve()
            self._dirty = False
        return self._cache

    def estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A_hat (12x15), B_hat (12x5), b_hat (12,))``: read-only views of one fresh array per change."""
        W = self.coefficients()
        return W[:, :NXR], W[:, NXR:NZ - 1], W[:, NZ - 1]

    def corrected_model(self, A, B, b) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The residual-corrected affine model ``(A + A_hat, B + B_hat, b + b_hat)`` (new arrays)."""
        A_hat, B_hat, b_hat = self.estimate()
        A, B, b = _chk("A", A, (NY, NXR)), _chk("B", B, (NY, NU)), _chk("b", b, (NY,))
        return A + A_hat, B + B_hat, b + b_hat

    def predict(self, x, r, u, A, B, b) -> np.ndarray:
        """Corrected ``xdot = (A + A_hat)[x; r] + (B + B_hat) u + b + b_hat`` (12,). Rejects bad input."""
        W = self.coefficients()
        z = np.concatenate([_chk("x", x, (NX,)), _chk("r", r, (NR,)), _chk("u", u, (NU,)), [1.0]])
        nom = np.hstack([_chk("A", A, (NY, NXR)), _chk("B", B, (NY, NU)), _chk("b", b, (NY,))[:, None]])
        if not (np.isfinite(z).all() and np.isfinite(nom).all()):
            raise ValueError("non-finite value in x, r, u, A, B or b")
        return (nom + W) @ z


class PerStanceEstimator:
    """One :class:`ResidualEstimator` per stance mode (the report's ``A_hat_s, B_hat_s, b_hat_s``).

    ``add(stance, ...)`` feeds the estimator of the active stance only, so each keeps the residual of its own
    mode across steps (the MPC horizon needs both: the current mode's fresh one and the next mode's from the
    previous step). ``mark_impact()`` marks every estimator. All other keyword arguments go to each
    ``ResidualEstimator``; ``stances`` defaults to ``("left", "right")``.
    """

    def __init__(self, stances: tuple[str, ...] = ("left", "right"), **estimator_kwargs):
        stances = tuple(stances)
        if not stances or len(set(stances)) != len(stances) or not all(isinstance(s, str) for s in stances):
            raise ValueError(f"stances must be distinct strings, got {stances!r}")
        self.stances = stances
        self.estimators = {s: ResidualEstimator(**estimator_kwargs) for s in stances}

    def __getitem__(self, stance: str) -> ResidualEstimator:
        try:
            return self.estimators[stance]
        except (KeyError, TypeError):
            raise ValueError(f"stance={stance!r} is not allowed; choose one of "
                             f"{', '.join(map(repr, self.stances))}") from None

    def add(self, stance: str, x, r, u, xdot, A, B, b, weight: float = 1.0, impact: bool = False) -> None:
        """``ResidualEstimator.add`` on the estimator of ``stance``; ``impact=True`` marks all first."""
        est = self[stance]
        if impact:
            est._fill_check(x, r, u, xdot, A, B, b, weight)  # reject bad input before marking anything
            self.mark_impact()
        est.add(x, r, u, xdot, A, B, b, weight=weight)

    def mark_impact(self) -> None:
        for est in self.estimators.values():
            est.mark_impact()

    def estimate(self, stance: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self[stance].estimate()

    def predict(self, stance: str, x, r, u, A, B, b) -> np.ndarray:
        return self[stance].predict(x, r, u, A, B, b)

    def corrected_model(self, stance: str, A, B, b) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self[stance].corrected_model(A, B, b)

    def reset(self) -> None:
        for est in self.estimators.values():
            est.reset()


def residual_label(x, r, u, xdot, A, B, b) -> np.ndarray:
    """The least-squares label ``xdot - (A [x; r] + B u + b)`` (12,), e.g. the nominal model's error."""
    xr = np.concatenate([_chk("x", x, (NX,)), _chk("r", r, (NR,))])
    return (_chk("xdot", xdot, (NX,)) - _chk("A", A, (NY, NXR)) @ xr
            - _chk("B", B, (NY, NU)) @ _chk("u", u, (NU,)) - _chk("b", b, (NY,)))
