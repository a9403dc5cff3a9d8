"""The reference-free nuisance Jacobian in per-track blocks, and the solves on it: linear in
frames and tracks (diagnose.reference_free profiles every residual over it).

Structure. The nuisance (diagnose.nuisance) is the camera height and TRACK_PARAMS per track.
A track's parameters move only the residuals of its own frames (uv, pos, size, pixel_sd and
the raw log flux ratio), except through the flux block's common log scale, profiled out over
all frames (Problem.flux_residual: lf - mean lf). So the whitened Jacobian is J = C S, with
  S   the raw Jacobian: column 0 (camera height) dense, the column of track k's parameter j
      non-zero only on the rows of track k's frames (the flux rows uncentred);
  C   the centring of the flux rows (identity elsewhere).
One model evaluation per parameter kind perturbs that parameter of every track at once and is
split by each row's frame's track: 1 + 3 evaluations beside the base point's instead of 1 + 3 K.
(An effect whose prediction for one frame read another track's trajectory would break this;
none of the library's does: the observability table of all 15 candidates on 96 frames, 16
tracks, matched the dense Jacobian's to 6e-9, 2026-12-25.)

Solves. min |R - J d| is min over d and a scalar c of |R - S d - c f| (f: 1 on the flux rows;
c the offset the centring removes). Per track, the local columns L_k are projected out (SVD of
each track's rows, batched over tracks with the same row count; the pseudo-inverse's cut-off
as numpy.linalg.pinv's, rcond times the largest singular value); the two global unknowns
(camera height, c) solve what is left; then each track's from its own rows. Damping
(Levenberg-Marquardt) adds a row sqrt(lam D_j) per parameter. Memory and time O(rows).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .nuisance import TRACK_PARAMS

N_LOCAL = len(TRACK_PARAMS)
RCOND = 1e-10  # (as the dense numpy.linalg.pinv it replaces)


def residual_layout(ev: dict, blocks) -> tuple[np.ndarray, np.ndarray]:
    """(frame index of each row of ev["r"], True on the flux rows), from the blocks' shapes:
    each block's first axis is the frame, its rows laid out frame after frame (ravel)."""
    frames, flux = [], []
    for b in blocks:
        a = np.asarray(ev[b])
        n = a.shape[0]
        per = a.size // n if n else 0
        frames.append(np.repeat(np.arange(n), per))
        flux.append(np.full(a.size, b == "flux"))
    return np.concatenate(frames), np.concatenate(flux)


def uncentred(ev: dict, blocks) -> np.ndarray:
    """ev["r"] (blocks in this order) with the flux rows before the common log scale is
    profiled out (Problem.evaluate's "flux_uncentred")."""
    r = np.array(ev["r"], dtype=float)
    _, flux = residual_layout(ev, blocks)
    r[flux] = np.ravel(ev["flux_uncentred"])
    return r


def track_jacobian(raw, eta, ev0: dict, blocks, step, hi=None) -> "TrackJacobian":
    """The forward-difference Jacobian of the whitened residuals in the nuisance eta
    ([camera height, TRACK_PARAMS per track], diagnose.nuisance), in 1 + 3 evaluations:
    raw(eta) -> Problem.evaluate's dict, ev0 = raw(eta); step per parameter, negated where
    eta + step would pass hi (as diagnose._numeric.jacobian). Tracks: ev0["obs"].track, 0..K-1."""
    eta = np.asarray(eta, dtype=float)
    step = np.asarray(step, dtype=float)
    h = step.copy() if hi is None else np.where(eta + step <= hi, step, -step)
    frame, flux = residual_layout(ev0, blocks)
    row_track = np.asarray(ev0["obs"].track)[frame]
    n_tracks = (eta.size - 1) // N_LOCAL
    f0 = uncentred(ev0, blocks)

    def column(idx):
        x = eta.copy()
        x[idx] += h[idx]
        return uncentred(raw(x), blocks) - f0

    camera = column(np.array([0])) / h[0]
    local = np.empty((f0.size, N_LOCAL))
    for j in range(N_LOCAL):
        idx = 1 + N_LOCAL * np.arange(n_tracks) + j
        local[:, j] = column(idx) / h[idx][row_track]
    return TrackJacobian(camera, local, row_track, flux, n_tracks)


@dataclasses.dataclass
class TrackJacobian:
    """J = C S (module docstring): camera (rows,) the camera height's raw column, local
    (rows, 3) each row's derivative in its own track's TRACK_PARAMS, row_track (rows,), flux
    (rows,) True on the flux rows, n_tracks."""

    camera: np.ndarray
    local: np.ndarray
    row_track: np.ndarray
    flux: np.ndarray
    n_tracks: int
    _undamped: object = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.camera.size, 1 + N_LOCAL * self.n_tracks)

    def _centre(self, x: np.ndarray) -> np.ndarray:
        x = np.array(x, dtype=float)
        if self.flux.any():
            x[self.flux] -= x[self.flux].mean(axis=0)
        return x

    def dense(self) -> np.ndarray:
        """J as a (rows, 1 + 3 K) array (small problems, tests)."""
        J = np.zeros(self.shape)
        J[:, 0] = self.camera
        rows = np.arange(self.camera.size)
        for j in range(N_LOCAL):
            J[rows, 1 + N_LOCAL * self.row_track + j] = self.local[:, j]
        return self._centre(J)

    def matvec(self, d: np.ndarray) -> np.ndarray:
        """J d for d (1 + 3 K,) or (1 + 3 K, q)."""
        d = np.asarray(d, dtype=float)
        loc = d[1:].reshape(self.n_tracks, N_LOCAL, *d.shape[1:])[self.row_track]
        col = self.camera if d.ndim == 1 else self.camera[:, None]
        lc = self.local if d.ndim == 1 else self.local[:, :, None]
        return self._centre(col * d[0] + (lc * loc).sum(axis=1))

    def column_norms2(self) -> np.ndarray:
        """|J e_j|^2 per parameter: diag(J^T J)."""
        m = max(int(self.flux.sum()), 1)
        nf = ~self.flux
        out = np.empty(self.shape[1])
        out[0] = self.camera[nf] @ self.camera[nf] + _centred_sq(self.camera[self.flux])
        sq = np.stack(
            [np.bincount(self.row_track, self.local[:, j] ** 2, self.n_tracks) for j in range(3)], 1
        )
        fs = np.stack(
            [
                np.bincount(self.row_track[self.flux], self.local[self.flux, j], self.n_tracks)
                for j in range(N_LOCAL)
            ],
            1,
        )
        out[1:] = (sq - fs**2 / m).ravel()
        return out

    def finite(self) -> "TrackJacobian":
        """numpy.nan_to_num(J, nan=0, posinf=0, neginf=0) in blocks: a non-finite entry is 0,
        and a column with a non-finite flux entry has all its flux rows 0 (centred, they are
        all non-finite)."""
        camera = np.where(np.isfinite(self.camera), self.camera, 0.0)
        if not np.isfinite(self.camera[self.flux]).all():
            camera[self.flux] = 0.0
        bad = np.zeros((self.n_tracks, N_LOCAL), dtype=bool)
        for j in range(N_LOCAL):
            nonfinite = ~np.isfinite(self.local[self.flux, j])
            bad[:, j] = np.bincount(self.row_track[self.flux], nonfinite, self.n_tracks) > 0
        ok = np.isfinite(self.local) & ~(self.flux[:, None] & bad[self.row_track])
        local = np.where(ok, self.local, 0.0)
        return dataclasses.replace(self, camera=camera, local=local, _undamped=None)

    def lstsq(self, R: np.ndarray, damping: np.ndarray | None = None) -> np.ndarray:
        """The minimum-norm d minimising |R - J d|^2 (+ sum_j damping_j d_j^2): R (rows,) or
        (rows, q); d (1 + 3 K,) or (1 + 3 K, q). pinv(J) @ R without forming J (the
        factorisation without damping is kept: the profile steps reuse it)."""
        if damping is None:
            if self._undamped is None:
                self._undamped = _factor(self, np.zeros(self.shape[1]))
            fac = self._undamped
        else:
            fac = _factor(self, np.asarray(damping, dtype=float))
        R = np.asarray(R, dtype=float)
        one = R.ndim == 1
        R = R[:, None] if one else R
        q = R.shape[1]
        Rr = []
        for tracks, idx, U, s_inv, Vt, G in fac.blocks:
            Rk = _padded(R[idx], N_LOCAL)
            Rr.append((Rk - U @ (U.transpose(0, 2, 1) @ Rk)).reshape(-1, q))
        if fac.camera_row:  # (its damping row)
            Rr.append(np.zeros((1, q)))
        dg = fac.global_pinv @ np.concatenate(Rr)  # (2, q): camera height, c
        d = np.zeros((self.shape[1], q))
        d[0] = dg[0]
        local = d[1:].reshape(self.n_tracks, N_LOCAL, q)
        for tracks, idx, U, s_inv, Vt, G in fac.blocks:
            rhs = U.transpose(0, 2, 1) @ (_padded(R[idx], N_LOCAL) - G @ dg)
            local[tracks] = Vt.transpose(0, 2, 1) @ (s_inv[:, :, None] * rhs)
        return d[:, 0] if one else d


@dataclasses.dataclass
class _Factor:
    """TrackJacobian.lstsq's factorisation at one damping: per group of tracks with the same
    row count (track ids, row indices (g, m), U (g, m + 3, 3) with the cut singular vectors
    zeroed, 1/s (0 where cut), Vt, the global columns G (g, m + 3, 2)); the pseudo-inverse of
    the global columns with the local ones projected out, and whether its last row is the
    camera height's damping row."""

    blocks: list
    global_pinv: np.ndarray
    camera_row: bool


def _padded(a: np.ndarray, rows: int) -> np.ndarray:
    """a (g, m, ...) with `rows` zero rows appended along axis 1 (the damping rows)."""
    return np.concatenate([a, np.zeros((a.shape[0], rows) + a.shape[2:])], 1)


def _factor(J: TrackJacobian, lam: np.ndarray) -> _Factor:
    """Module docstring, Solves: per track an SVD of its local columns and damping rows."""
    glob = np.stack([J.camera, J.flux.astype(float)], 1)  # camera height, c
    lam_loc = lam[1:].reshape(J.n_tracks, N_LOCAL)
    blocks = []
    for tracks, idx in _track_groups(J.row_track, J.n_tracks):
        # a track's rows, then its damping rows (sqrt(lam_j) on parameter j)
        L = np.concatenate([J.local[idx], np.sqrt(lam_loc[tracks])[:, :, None] * np.eye(3)], 1)
        U, s, Vt = np.linalg.svd(L, full_matrices=False)
        blocks.append([tracks, idx, U, s, Vt, _padded(glob[idx], N_LOCAL)])
    # the cut-off: RCOND x the largest singular value (those of the blocks and the camera
    # column bound |J| from below within a factor sqrt(columns))
    smax = max([float(np.linalg.norm(J.camera))] + [float(b[3].max()) for b in blocks])
    Gr = []
    for b in blocks:
        keep = b[3] > RCOND * smax
        b[2] = U = b[2] * keep[:, None, :]
        b[3] = np.where(keep, 1.0 / np.where(keep, b[3], 1.0), 0.0)
        G = b[5]
        Gr.append((G - U @ (U.transpose(0, 2, 1) @ G)).reshape(-1, 2))
    camera_row = bool(lam[0] > 0)
    if camera_row:
        Gr.append(np.array([[np.sqrt(lam[0]), 0.0]]))
    return _Factor(blocks, np.linalg.pinv(np.concatenate(Gr), rcond=RCOND), camera_row)


def _centred_sq(x: np.ndarray) -> float:
    return float(((x - x.mean()) ** 2).sum()) if x.size else 0.0


def _track_groups(row_track, n_tracks) -> list[tuple[np.ndarray, np.ndarray]]:
    """Tracks grouped by their row count: (track ids (g,), row indices (g, m)) per group."""
    order = np.argsort(row_track, kind="stable")
    counts = np.bincount(row_track, minlength=n_tracks)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = []
    for m in np.unique(counts):
        tracks = np.flatnonzero(counts == m)
        idx = order[starts[tracks][:, None] + np.arange(m)]
        out.append((tracks, idx))
    return out
