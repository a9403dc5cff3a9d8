"""The codec's share of the bound from the frame's own lamp pair (estimate.codec.pair_shift_cov,
codec_frame_cov): against the errors of lamp pairs drawn here (closed-form disks) and coded
through libx264 by PyAV directly."""

import io

import numpy as np
import pytest

from effects.loading import codec_effect
from estimate.codec import codec_frame_cov, pair_shift_cov
from estimate.crb import frame_bound
from estimate.detect import detect_lamps
from estimate.measure import pair_centres
from estimate.track import FrameObs

H, W, SEP_PX, RADIUS_PX = 128, 224, 77.5, 3.8
DET = dict(lamp_size_ratio=0.1, fit_max_radius_px=6.5)


def disk_pair(u0: float, v0: float, sub: int = 8, radius_px: float = RADIUS_PX) -> np.ndarray:
    """(H, W) coverage of two disks (radius_px, SEP_PX apart in u) at (u0, v0) px, sub x sub
    samples per pixel (pixel (i, j) spans [j, j + 1] x [i, i + 1])."""
    s = (np.arange(sub) + 0.5) / sub
    x = (np.arange(W)[:, None] + s).ravel()
    y = (np.arange(H)[:, None] + s).ravel()
    d = lambda c: (x[None, :] - c) ** 2 + (y[:, None] - v0) ** 2 <= radius_px**2  # noqa: E731
    inside = d(u0) | d(u0 + SEP_PX)
    return inside.reshape(H, sub, W, sub).mean(axis=(1, 3))


def x264_intra(red: np.ndarray, crf: int = 23) -> np.ndarray:
    """A linear red plane (fraction of full scale) as 8-bit RGB (1, 0.02, 0.01) through one
    libx264 intra frame (ultrafast, zerolatency, yuv420p) and back: the decoded red plane."""
    import av

    rgb = np.clip(np.round(red[..., None] * np.array([1.0, 0.02, 0.01]) * 255), 0, 255)
    buf = io.BytesIO()
    with av.open(buf, "w", format="h264") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.options = {"crf": str(crf), "preset": "ultrafast", "tune": "zerolatency"}
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb.astype(np.uint8)), "rgb24")
        for p in [*s.encode(frame), *s.encode()]:
            c.mux(p)
    with av.open(io.BytesIO(buf.getvalue()), "r", format="h264") as d:
        out = next(iter(d.decode(video=0))).to_ndarray(format="rgb24")
    return out[..., 0] / 255.0


def test_codec_frame_cov_with_a_diagonal_pair_cov_is_the_per_frame_bound():
    """M C M^T with C = var I equals estimate.crb's per-frame bound with that variance (both
    are var (A^T A)^-1); the lamps' u shifts anti-correlated raise the range's (x) variance
    (the separation's variance doubles: 4 var against 2 var) and lower the lateral (y)."""
    K = np.array([[1000.0, 0, 600], [0, 1000.0, 400], [0, 0, 1]])
    R = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]]).T  # camera z along world x
    left = np.array([15.0, 0.5, 0.1])
    off = np.array([0.0, -1.0, 0.0])
    P = np.stack([left, left + off]) @ R
    uv = (P @ K.T)[:, :2] / P[:, 2:]
    o = FrameObs("f", 0.0, K, R, off, 0.0, uv, np.zeros(2), np.ones(2), np.ones(2))
    o.codec_cov_px2 = 0.02 * np.eye(4)
    got = codec_frame_cov(o, left)
    want = frame_bound(uv, R, K, left, off, np.full(2, 0.02), np.full(2, 0.02), 1.0)
    assert np.allclose(got, want, rtol=1e-9)
    o.codec_cov_px2[0, 2] = o.codec_cov_px2[2, 0] = -0.02
    anti = codec_frame_cov(o, left)
    assert anti[0, 0] > 1.5 * got[0, 0] and anti[1, 1] < got[1, 1]


@pytest.mark.slow
def test_pair_shift_cov_predicts_the_separation_error_of_pairs_coded_here():
    """Lamp pairs at random sub-pixel and block phases (seed 3), noisy, coded once here (PyAV): the
    rms of the separation's change by the codec (u_r - u_l) against the pair covariance
    stated for each coded frame's fitted pair ([-1, 0, 1, 0] C [-1, 0, 1, 0]^T), within the
    Monte Carlo's spread (10 frames, each its own phases: the ratio's sd ~0.25; measured
    1.11)."""
    codec = codec_effect("h264i:23", 1.0, "linear")
    rng = np.random.default_rng(3)
    errs, pred = [], []
    g = np.array([-1.0, 0.0, 1.0, 0.0])
    for _ in range(10):
        u0, v0 = 40 + rng.uniform(0, 16), 40 + rng.uniform(0, 16)
        # (sensor noise, 0.4 % of full scale, under the codec's 8 bits' step)
        clean = 0.8 * disk_pair(u0, v0) + rng.normal(0.0, 0.004, (H, W))
        before = pair_centres(clean.astype(np.float32), DET)
        coded = x264_intra(clean).astype(np.float32)
        det = detect_lamps(coded, **DET, codec=codec)
        assert before is not None and det.usable, det.reason
        after = [(b.fit.u, b.fit.v) for b in (det.left, det.right)]
        errs.append(np.subtract(after, before).ravel() @ g)
        C = pair_shift_cov(det, codec, lambda w: pair_centres(w, {**DET, "codec": codec}))
        assert C is not None and C.shape == (4, 4)
        pred.append(g @ C @ g)
    ratio = np.sqrt(np.mean(np.square(errs)) / np.mean(pred))
    assert 0.6 < ratio < 1.6, ratio
