"""The reference-free nuisance Jacobian in per-track blocks (diagnose.nuisance_jacobian) against
dense references built here: a dense Jacobian from one forward difference per nuisance
parameter on a rendered multi-track recording without a reference, numpy.linalg.pinv for the
solves, the normal equations for the damped (Levenberg-Marquardt) step."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from _datasets import render_small
from diagnose.nuisance_jacobian import TrackJacobian, residual_layout

# 2 ego speeds x 2 gaps = 4 tracks of 3 frames (360 x 240).
SETS = (
    "sweep.ego_speeds_mps=[10,30]",
    "sweep.target_speeds_mps=[0]",
    "sweep.gaps_m=[8,14]",
    "sweep.lateral_offsets_m=[0.5]",
    "sweep.n_frames=3",
    "camera.mount_height_m=1.2",
)


def _dense_from_blocks(camera, local, row_track, flux, n_tracks) -> np.ndarray:
    """The dense J = C S written out entry by entry (independent of TrackJacobian.dense)."""
    rows = camera.size
    S = np.zeros((rows, 1 + 3 * n_tracks))
    for i in range(rows):
        S[i, 0] = camera[i]
        for j in range(3):
            S[i, 1 + 3 * row_track[i] + j] = local[i, j]
    J = S.copy()
    J[flux] = S[flux] - S[flux].mean(axis=0)
    return J


def _random_blocks(seed=0, counts=(4, 7, 4, 1, 9)):
    rng = np.random.default_rng(seed)
    row_track = np.concatenate([np.full(c * 5, k) for k, c in enumerate(counts)])
    rng.shuffle(row_track)  # (a track's rows are spread over the blocks, as in the residual)
    rows = row_track.size
    flux = rng.random(rows) < 0.3
    return rng.normal(size=rows), rng.normal(size=(rows, 3)), row_track, flux, len(counts)


def test_blocks_solve_as_the_dense_pseudo_inverse_and_normal_equations():
    camera, local, row_track, flux, k = _random_blocks()
    local[row_track == 3, 2] = 0.0  # a parameter no row sees (the minimum-norm answer: 0)
    J = TrackJacobian(camera, local, row_track, flux, k)
    D = _dense_from_blocks(camera, local, row_track, flux, k)
    np.testing.assert_allclose(J.dense(), D, rtol=0, atol=1e-12)
    rng = np.random.default_rng(1)
    d = rng.normal(size=D.shape[1])
    np.testing.assert_allclose(J.matvec(d), D @ d, atol=1e-12)
    np.testing.assert_allclose(J.column_norms2(), (D**2).sum(0), atol=1e-10)
    R = rng.normal(size=(D.shape[0], 2))
    ref = np.linalg.pinv(D, rcond=1e-10) @ R
    np.testing.assert_allclose(J.lstsq(R), ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    np.testing.assert_allclose(J.lstsq(R[:, 0]), ref[:, 0], atol=1e-10 * np.abs(ref).max())
    lam = 0.3 * (D**2).sum(0) + 0.01
    damped = np.linalg.solve(D.T @ D + np.diag(lam), D.T @ R)
    np.testing.assert_allclose(J.lstsq(R, lam), damped, atol=1e-10 * np.abs(damped).max())
    # a non-finite entry is 0 in the dense J as numpy.nan_to_num makes it
    local = local.copy()
    local[np.flatnonzero(flux & (row_track == 1))[0], 0] = np.nan
    local[np.flatnonzero(~flux & (row_track == 2))[0], 1] = np.inf
    bad = TrackJacobian(camera, local, row_track, flux, k).finite()
    D_bad = np.nan_to_num(_dense_from_blocks(camera, local, row_track, flux, k), posinf=0.0)
    np.testing.assert_allclose(bad.dense(), D_bad, atol=1e-12)


def test_residual_layout_follows_the_blocks_frame_after_frame():
    ev = {"uv": np.zeros((3, 2, 2)), "pos": np.zeros((3, 3)), "flux": np.zeros((3, 2))}
    frame, flux = residual_layout(ev, ("uv", "pos", "flux"))
    assert frame.tolist() == [0] * 4 + [1] * 4 + [2] * 4 + [0, 0, 0, 1, 1, 1, 2, 2, 2] + [
        0,
        0,
        1,
        1,
        2,
        2,
    ]
    assert flux.tolist() == [False] * 21 + [True] * 6


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    from diagnose.data import load
    from diagnose.noise import Noise
    from diagnose.reference_free import Problem

    root = tmp_path_factory.mktemp("nuisance_jacobian")
    ds = shutil.copytree(render_small(root / "rendered", SETS), root / "no_reference")
    (ds / "truth.json").unlink()
    (ds / "truth.csv").unlink(missing_ok=True)
    obs = load(ds, without_reference=True)
    return Problem(obs, Noise()), obs


def _dense_fd(prob, eta, step):
    """One forward difference per nuisance parameter, as the dense path took them."""
    r0 = prob.raw([], eta)["r"]
    J = np.empty((r0.size, eta.size))
    for i in range(eta.size):
        x = eta.copy()
        x[i] += step[i]
        J[:, i] = (prob.raw([], x)["r"] - r0) / step[i]
    return J


@pytest.mark.slow
def test_a_rendered_recording_without_reference_gets_the_dense_jacobian_and_fit(problem):
    from diagnose._numeric import least_squares
    from diagnose.reference_free import initial_tracks

    prob, obs = problem
    assert len(set(obs.track.tolist())) == 4
    step = prob.nu.scale() * 1e-3
    D = _dense_fd(prob, prob.eta0, step)
    J = prob.nuisance_jacobian([], prob.eta0, step)
    scale = np.abs(D).max(axis=0)
    np.testing.assert_allclose(J.dense() / scale, D / scale, rtol=0, atol=1e-8)
    # the profile step: pinv of the dense Jacobian
    ev = prob.raw([], prob.eta0 + 0.01 * prob.nu.scale())
    ref = np.linalg.pinv(D, rcond=1e-10) @ ev["r"]
    np.testing.assert_allclose(prob.J_n.lstsq(ev["r"]), ref, atol=1e-8 * np.abs(ref).max())
    # the start: the dense Levenberg-Marquardt from the same estimator start ends at the same
    # trajectories, well within their sigmas
    _, nu, eta = initial_tracks(obs)
    lo, hi = np.full(eta.size, -np.inf), np.full(eta.size, np.inf)
    lo[0], hi[0] = 0.05, 10.0
    dense = least_squares(lambda x: prob.raw([], x)["r"], eta, lo, hi, nu.scale(), max_iter=40)
    sigma = np.sqrt(np.diag(np.linalg.pinv(D.T @ D)))
    assert np.abs(dense.x - prob.eta0).max() < 0.05 * sigma.min()


def test_the_start_lines_per_track_are_each_tracks_least_squares_line():
    from diagnose.reference_free import _track_lines

    rng = np.random.default_rng(2)
    track = np.array([0, 1, 0, 2, 1, 0, 2, 1, 3])
    tau = rng.uniform(0, 2, size=track.size)
    tau[track == 2] = 0.7  # one instant: no slope (c1 = 0, c0 the mean)
    x = rng.normal(size=track.size)
    c0, c1 = _track_lines(track, np.bincount(track), tau, x)
    for k in range(4):
        sel = track == k
        if np.ptp(tau[sel]) > 0:
            ref = np.linalg.lstsq(np.stack([np.ones(sel.sum()), tau[sel]], 1), x[sel], rcond=None)[
                0
            ]
        else:
            ref = [x[sel].mean(), 0.0]
        np.testing.assert_allclose([c0[k], c1[k]], ref, atol=1e-12)


@pytest.mark.slow
def test_the_joint_covariance_takes_the_scene_columns_a_dense_difference_gives(problem):
    # diagnose.identifiability's Jacobian: the effects' columns one difference each, the scene
    # unknowns' in per-track blocks - the same columns as one difference per scene unknown.
    from diagnose.fit import fit_effect
    from diagnose.identifiability import _jacobian
    from diagnose.joint_fit import JointParams

    prob, _ = problem
    fits = [fit_effect(prob, "camera_attitude")]
    labels, J, _, ev = _jacobian(prob, [], JointParams(prob, fits))
    eta = np.asarray(ev["nuisance"], dtype=float)
    scene = [i for i, lab in enumerate(labels) if lab.startswith("scene.")]
    assert len(scene) == eta.size
    effects = JointParams(prob, fits)
    J_ref = np.empty((J.shape[0], eta.size))
    r0 = prob.raw(effects.at(effects.x0), eta)["r"]
    step = prob.nu.scale() * 1e-3
    for i in range(eta.size):
        x = eta.copy()
        x[i] += step[i]
        J_ref[:, i] = (prob.raw(effects.at(effects.x0), x)["r"] - r0) / step[i]
    J_ref = np.nan_to_num(J_ref, nan=0.0, posinf=0.0, neginf=0.0)
    scale = np.abs(J_ref).max()
    assert np.abs(J[:, scene] - J_ref).max() < 1e-6 * scale
