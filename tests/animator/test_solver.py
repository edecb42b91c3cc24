"""The weight solver: exact bounded least squares, similarity removal, post-processing, pose awareness."""

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from aam.errors import MeshError, ModelError
from animator.solve.expression_db import ExpressionDatabase
from animator.solve.projection import Camera, Pose, distance_for_face_size, project
from animator.solve.boxqp import solve_box_qp
from animator.solve.filters import ExponentialFilter, OneEuroFilter
from animator.solve.solver import PoseAwareSolver, WeightSolver, normalise_weights


def synthetic_db(seed=0, n=30):
    rng = np.random.default_rng(seed)
    s0 = rng.normal(size=(n, 2))
    means = np.concatenate([s0[None], s0[None] + 0.2 * rng.normal(size=(6, n, 2))])
    return ExpressionDatabase(means)


def transform(shapes, rng):
    """Random similarity per shape (scale 50-300 px, any rotation, translation)."""
    K = len(shapes)
    a = rng.uniform(50, 300, K) * np.exp(1j * rng.uniform(-np.pi, np.pi, K))
    t = rng.uniform(0, 600, K) + 1j * rng.uniform(0, 400, K)
    z = (shapes[..., 0] + 1j * shapes[..., 1]) * a[:, None] + t[:, None]
    return np.stack([z.real, z.imag], -1)


def truth(rng, K):
    return rng.uniform(0, 1, (K, 6)) * (rng.uniform(size=(K, 6)) < 0.6)


# ------------------------------------------------------------------ the QP

def test_box_qp_matches_bvls():
    rng = np.random.default_rng(1)
    As = rng.normal(size=(200, 20, 6))
    ys = rng.normal(size=(200, 20)) * 3
    H = np.einsum("kmi,kmj->kij", As, As)
    g = -np.einsum("kmi,km->ki", As, ys)
    xb = solve_box_qp(H, g)
    for k in range(200):
        ref = lsq_linear(As[k], ys[k], bounds=(0, 1), method="bvls", tol=1e-14).x
        np.testing.assert_allclose(solve_box_qp(H[k], g[k]), ref, atol=1e-9)
        np.testing.assert_allclose(xb[k], ref, atol=1e-9)
    assert xb.min() >= 0 and xb.max() <= 1
    assert np.mean((xb == 0) | (xb == 1)) > 0.2  # the test really exercises active bounds


def test_box_qp_mixed_free_and_bounded():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(30, 5))
    y = rng.normal(size=30) * 4
    lo = np.array([-np.inf, -np.inf, 0, 0, 0])
    hi = np.array([np.inf, np.inf, 1, 1, 1])
    x = solve_box_qp(A.T @ A, -A.T @ y, lo, hi)
    ref = lsq_linear(A, y, bounds=(lo, hi), method="bvls", tol=1e-14).x
    np.testing.assert_allclose(x, ref, atol=1e-9)


# ------------------------------------------------------------------ exact recovery

@pytest.mark.parametrize("seed", [0, 1])
def test_recovers_known_weights_exactly(seed):
    db = synthetic_db(seed)
    rng = np.random.default_rng(seed + 10)
    B = truth(rng, 100)
    Y = transform(np.stack([db.synthesize(b) for b in B]), rng)
    s = WeightSolver(db)
    np.testing.assert_allclose(s.solve_raw(Y), B, atol=1e-9)
    for k in range(10):  # single-frame path
        np.testing.assert_allclose(s.solve_raw(Y[k]), B[k], atol=1e-9)
        r = s.solve(Y[k])
        assert r.residual < 1e-6
        np.testing.assert_allclose(r.actions, B[k], atol=1e-9)


def test_recovers_head_weights_exactly(head):
    db = ExpressionDatabase.from_head(head)
    rng = np.random.default_rng(4)
    B = truth(rng, 50)
    Y = transform(np.stack([db.synthesize(b) for b in B]), rng)
    np.testing.assert_allclose(WeightSolver(db).solve_raw(Y), B, atol=1e-9)


def test_bounds_are_respected_and_optimal():
    db = synthetic_db(3)
    rng = np.random.default_rng(5)
    B = rng.uniform(-0.8, 1.8, (40, 6))  # out of range: the solve must clip *optimally*
    Y = transform(np.stack([db.synthesize(b) for b in B]), rng)
    s = WeightSolver(db)
    b = s.solve_raw(Y)
    assert b.min() >= 0 and b.max() <= 1
    assert np.any(b == 0) and np.any(b == 1)
    # same problem through scipy: remove the similarity exactly as described, then BVLS
    for k in range(5):
        z = Y[k, :, 0] + 1j * Y[k, :, 1]
        z = z - z.mean()
        Q = np.stack([z, 1j * z])
        Q = np.concatenate([Q.real, Q.imag], 1)
        Q, _ = np.linalg.qr(Q.T)
        proj = lambda v: v - Q @ (Q.T @ v)
        flat = lambda s2: np.concatenate([s2[:, 0] - s2[:, 0].mean(), s2[:, 1] - s2[:, 1].mean()])
        A = np.stack([proj(flat(d)) for d in db.deltas], 1)
        rhs = -proj(flat(db.s0))
        ref = lsq_linear(A, rhs, bounds=(0, 1), method="bvls", tol=1e-14).x
        np.testing.assert_allclose(b[k], ref, atol=1e-8)


def _weighted_reference(db, y, w):
    """Bounded weighted least squares over (similarity, weights) by scipy, straight from the definition."""
    n = db.n_points
    x, yy = y[:, 0], y[:, 1]
    A_T = np.zeros((2 * n, 4))
    A_T[:n, 0], A_T[:n, 1], A_T[:n, 2] = x, -yy, 1.0
    A_T[n:, 0], A_T[n:, 1], A_T[n:, 3] = yy, x, 1.0
    A = np.hstack([A_T, -np.concatenate([db.deltas[..., 0], db.deltas[..., 1]], axis=1).T])
    rhs = np.concatenate([db.s0[:, 0], db.s0[:, 1]])
    sw = np.sqrt(np.concatenate([w, w]))
    lo, hi = np.r_[np.full(4, -np.inf), np.zeros(6)], np.r_[np.full(4, np.inf), np.ones(6)]
    fit = lsq_linear(A * sw[:, None], rhs * sw, bounds=(lo, hi), method="bvls", tol=1e-14)
    return fit.x[4:], np.sqrt(2.0 * fit.cost / w.sum())   # weights, point-weighted RMS residual


def test_the_jaw_weighs_less_and_the_weighted_solve_is_exact(head):
    from animator.solve.solver import JAW_WEIGHT, default_point_weights
    from aam.templates import IBUG68
    db = ExpressionDatabase.from_head(head)
    w = default_point_weights(db)
    jaw = list(IBUG68.groups["jaw"])
    assert np.all(w[jaw] == JAW_WEIGHT) and np.sum(w == 1.0) == 68 - len(jaw)
    s, plain = WeightSolver(db), WeightSolver(db, point_weights=None)
    np.testing.assert_array_equal(s.point_weights, w)
    assert plain.point_weights is None
    rng = np.random.default_rng(11)
    B = truth(rng, 40)
    Y = transform(np.stack([db.synthesize(b) for b in B]), rng)
    np.testing.assert_allclose(s.solve_raw(Y), B, atol=1e-9)            # noise-free: still exact
    noisy = Y + rng.normal(size=Y.shape) * 3.0
    batch = s.solve_raw(noisy)
    _, batch_res = s.solve_raw(noisy, return_residual=True)
    for k in range(8):                                                   # the definition, by scipy
        ref, res = _weighted_reference(db, noisy[k], w)
        np.testing.assert_allclose(s.solve_raw(noisy[k]), ref, atol=1e-7)
        np.testing.assert_allclose(batch[k], ref, atol=1e-7)
        assert s.solve(noisy[k]).residual == pytest.approx(res, rel=1e-6)
        assert batch_res[k] == pytest.approx(res, rel=1e-6)


def test_a_slipping_jaw_disturbs_the_eye_and_brow_weights_less(head):
    """A fitter's jaw error (the contour drawn in or out and shifted, as in-the-wild fits do) moved
    the similarity every weight is read through; with the jaw weighted down it moves them less."""
    from aam.templates import IBUG68
    db = ExpressionDatabase.from_head(head)
    rng = np.random.default_rng(12)
    B = truth(rng, 200)
    Y = np.stack([db.synthesize(b) for b in B])
    jaw = list(IBUG68.groups["jaw"])
    iod = np.linalg.norm(Y[:, 45] - Y[:, 36], axis=1)
    centre = Y[:, 27:36].mean(axis=1, keepdims=True)
    scale = 1.0 + rng.normal(0, 0.04, (len(Y), 1, 1))
    slip = rng.normal(0, 0.04, (len(Y), 1, 2)) * iod[:, None, None]
    Y[:, jaw] = centre + (Y[:, jaw] - centre) * scale + slip
    Y = transform(Y, rng)
    err = {name: np.abs(WeightSolver(db, point_weights=pw).solve_raw(Y) - B)
           for name, pw in (("weighted", "auto"), ("equal", None))}
    eyes_brows = slice(2, 6)
    assert err["weighted"][:, eyes_brows].mean() < 0.6 * err["equal"][:, eyes_brows].mean()
    assert err["weighted"].mean() < err["equal"].mean()


def test_point_weights_are_checked():
    db = synthetic_db()
    assert WeightSolver(db).point_weights is None         # no built-in template of 30 points: equal
    with pytest.raises(ModelError, match="point_weights"):
        WeightSolver(db, point_weights=np.ones(29))
    with pytest.raises(ModelError, match="point_weights"):
        WeightSolver(db, point_weights=-np.ones(30))
    with pytest.raises(ValueError, match="point_weights"):
        WeightSolver(db, point_weights="jaw")
    with pytest.raises(ValueError, match="procrustes"):
        WeightSolver(db, alignment="procrustes", point_weights=np.ones(30))


def test_procrustes_variant_is_bounded_and_close_for_small_expressions():
    db = synthetic_db(6)
    rng = np.random.default_rng(6)
    B = 0.1 * truth(rng, 30)
    Y = transform(np.stack([db.synthesize(b) for b in B]), rng)
    b = WeightSolver(db, alignment="procrustes").solve_raw(Y)
    assert b.min() >= 0 and b.max() <= 1
    assert np.abs(b - B).mean() < 0.03


def test_batch_equals_single_frames():
    db = synthetic_db(7)
    rng = np.random.default_rng(7)
    Y = transform(np.stack([db.synthesize(b) for b in rng.uniform(-0.2, 1.2, (20, 6))]), rng)
    Y += rng.normal(size=Y.shape) * 2
    s = WeightSolver(db)
    actions, weights, raw = s.solve_batch(Y)
    for k in range(20):
        np.testing.assert_allclose(raw[k], s.solve_raw(Y[k]), atol=1e-10)
    np.testing.assert_allclose(weights.sum(1), 1)


def test_input_errors():
    s = WeightSolver(synthetic_db())
    with pytest.raises(ModelError, match=r"\(30, 2\)"):
        s.solve(np.zeros((68, 2)))
    with pytest.raises(ModelError, match="coincide"):
        s.solve(np.ones((30, 2)))
    with pytest.raises(ModelError, match="non-finite"):
        s.solve(np.full((30, 2), np.nan))
    with pytest.raises(ValueError, match="smoothing"):
        WeightSolver(synthetic_db(), smoothing="kalman")


# ------------------------------------------------------------------ post-processing

def test_normalised_weights():
    np.testing.assert_allclose(normalise_weights(np.zeros(6)), [1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(normalise_weights([0.3, 0, 0, 0, 0, 0]), [0.7, 0.3, 0, 0, 0, 0, 0])
    w = normalise_weights([1, 1, 0.5, 0, 0, 0])
    np.testing.assert_allclose(w, [0, 0.4, 0.4, 0.2, 0, 0, 0])
    W = normalise_weights(np.random.default_rng(0).uniform(0, 1, (50, 6)))
    np.testing.assert_allclose(W.sum(1), 1)
    assert W.min() >= 0


def test_neutral_calibration_removes_the_users_identity():
    db = synthetic_db(8)
    rng = np.random.default_rng(8)
    # a face unlike the database mean, partly along the smile delta (a user with a wide mouth)
    user_neutral = db.s0 + 0.3 * db.deltas[1] + 0.05 * rng.normal(size=db.s0.shape)
    s = WeightSolver(db)
    frame = transform(user_neutral[None], rng)[0]
    assert s.solve_raw(frame).max() > 0.05  # uncalibrated, the identity reads as expressions
    s.calibrate_neutral(frame)
    assert s.calibrated
    np.testing.assert_allclose(s.solve_raw(transform(user_neutral[None], rng)[0]), 0, atol=1e-9)
    b = np.array([0, 0.5, 0, 0.8, 0, 0.2])
    # the user's expressions: their own neutral (in the database frame) plus the action deltas
    from aam.procrustes import similarity_align
    own = similarity_align(user_neutral, db.s0)[0]
    expr = transform((own + np.tensordot(b, db.deltas, 1))[None], rng)[0]
    np.testing.assert_allclose(s.solve_raw(expr), b, atol=1e-9)
    s.clear_calibration()
    assert not s.calibrated


def test_gain_and_clamp():
    db = synthetic_db(9)
    rng = np.random.default_rng(9)
    b = np.array([0.2, 0.4, 0.6, 0.1, 0.0, 0.9])
    y = transform(db.synthesize(b)[None], rng)[0]
    s = WeightSolver(db, gains=[2, 1, 1, 3, 1, 1], clamp=(0.0, 0.8))
    r = s.solve(y)
    np.testing.assert_allclose(r.raw, b, atol=1e-9)
    np.testing.assert_allclose(r.actions, [0.4, 0.4, 0.6, 0.3, 0.0, 0.8], atol=1e-9)
    np.testing.assert_allclose(r.weights, normalise_weights(r.actions))
    assert set(r.as_dict()) == {"normal", "mouth_opened", "smile", "right_eye_closed", "left_eye_closed",
                                "right_eyebrow_raised", "left_eyebrow_raised"}


def test_smoothing_filters():
    rng = np.random.default_rng(10)
    x = 0.5 + 0.1 * rng.normal(size=(300, 6))
    for f in (ExponentialFilter(0.2), OneEuroFilter(min_cutoff=1.0, beta=0.0)):
        y = np.array([f(v, 1 / 30) for v in x])
        assert y[50:].std() < 0.5 * x[50:].std()      # jitter reduced
        assert abs(y[50:].mean() - 0.5) < 0.02          # no bias
        f.reset()
        step = np.array([f(np.full(6, v), 1 / 30) for v in [0.0] * 10 + [1.0] * 200])
        assert step[-1, 0] > 0.99                        # follows a step eventually
    f = OneEuroFilter(min_cutoff=1.0, beta=0.0)
    slow = np.array([f(np.full(6, v), 1 / 30) for v in [0.0] * 5 + [1.0] * 5])[-1, 0]
    f = OneEuroFilter(min_cutoff=1.0, beta=5.0)
    fast = np.array([f(np.full(6, v), 1 / 30) for v in [0.0] * 5 + [1.0] * 5])[-1, 0]
    assert fast > slow  # beta lets fast motion through with less lag


def test_solver_smoothing_in_sequence():
    db = synthetic_db(11)
    rng = np.random.default_rng(11)
    b = np.full(6, 0.5)
    Y = transform(np.stack([db.synthesize(b)] * 60), rng) + rng.normal(size=(60, 30, 2)) * 3
    raw = WeightSolver(db).solve_batch(Y)[0]
    sm = WeightSolver(db, smoothing="exponential", alpha=0.2).solve_batch(Y)[0]
    assert np.abs(np.diff(sm[20:], axis=0)).mean() < 0.5 * np.abs(np.diff(raw[20:], axis=0)).mean()


# ------------------------------------------------------------------ pose awareness

def test_pose_aware_solver_is_exact_under_perspective(head):
    cam = Camera(focal=800)
    rng = np.random.default_rng(12)
    B = truth(rng, 20)
    d = distance_for_face_size(head, 200, cam.focal)
    Y = []
    for b in B:
        pose = Pose(yaw=rng.uniform(-20, 20), pitch=rng.uniform(-20, 20), roll=rng.uniform(-30, 30),
                    translation=np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), -d]))
        Y.append(project(head.landmark_points(b), pose, cam))
    Y = np.stack(Y)
    b, res, R = PoseAwareSolver(head, camera=cam).solve_raw(Y, return_residual=True, return_pose=True)
    np.testing.assert_allclose(b, B, atol=1e-8)
    assert res.max() < 1e-8 and R.shape == (20, 3, 3)
    # the 2-D solver cannot remove yaw/pitch: it is clearly worse on the same frames
    db = ExpressionDatabase.from_head(head)
    assert np.abs(WeightSolver(db).solve_raw(Y) - B).mean() > 0.05
    # weak perspective: exact on orthographic projections
    weak = Camera(focal=800, perspective=False)
    Yw = np.stack([project(head.landmark_points(b), Pose(yaw=15, pitch=-10, roll=20), weak) for b in B])
    np.testing.assert_allclose(PoseAwareSolver(head, iterations=30).solve_raw(Yw), B, atol=1e-4)


# ------------------------------------------------------------------ command line

def test_cli_animate_writes_weights_csv(tmp_path):
    """End to end on real photos: tiny AAM, detect, fit, solve, CSV (no GL)."""
    import argparse
    import csv
    import shutil

    from tests.conftest import dataset_path
    from aam.dataset import find_labelled_images
    from aam.model_io import save_aam
    from aam.templates import IBUG68
    from aam.training import train_aam
    from animator import cli_animate

    train = find_labelled_images(dataset_path("lfpw", "trainset"))[:12]
    pairs = [it.load() for it in train]
    model = train_aam([p[0] for p in pairs], [p[1] for p in pairs], IBUG68, diagonal=80, scales=(1.0,),
                      n_shape=(6,), n_appearance=(10,))
    save_aam(model, tmp_path / "m.aam")
    (tmp_path / "imgs").mkdir()
    for it in find_labelled_images(dataset_path("lfpw", "testset"))[:2]:
        shutil.copy(it.image_path, tmp_path / "imgs")
    ap = argparse.ArgumentParser()
    cli_animate.add_parser(ap.add_subparsers())
    args = ap.parse_args(["animate", str(tmp_path / "m.aam"), str(tmp_path / "imgs"), "--out", str(tmp_path / "w.csv")])
    try:
        rc = args.func(args)
    except MeshError as e:
        pytest.skip(f"default head unavailable: {e}")
    assert rc == 0
    rows = list(csv.DictReader(open(tmp_path / "w.csv")))
    assert len(rows) == 2 and all(r["face"] == "1" for r in rows)
    for r in rows:
        w = [float(r[a]) for a in ("normal", "mouth_opened", "smile", "right_eye_closed", "left_eye_closed",
                                   "right_eyebrow_raised", "left_eyebrow_raised")]
        assert abs(sum(w) - 1) < 1e-5 and min(w) >= 0
    bad = ap.parse_args(["animate", str(tmp_path / "none.aam"), str(tmp_path / "imgs"), "--out", str(tmp_path / "x.csv")])
    assert bad.func(bad) == 2 and not (tmp_path / "x.csv").exists()


def test_pose_aware_warm_start_matches_cold_solve(head):
    cam = Camera(focal=800)
    d = distance_for_face_size(head, 200, cam.focal)
    t = np.arange(40) / 30
    B = np.clip(0.5 + 0.5 * np.sin(t[:, None] * np.array([1, 1.3, 2, 2.2, 0.7, 0.9]) + np.arange(6)), 0, 1)
    Y = np.stack([project(head.landmark_points(b), Pose(yaw=15 * np.sin(tt), pitch=5, roll=10 * np.sin(tt),
                                                       translation=np.array([0, 0, -d])), cam)
                  for b, tt in zip(B, t)])
    s = PoseAwareSolver(head, camera=cam)
    warm = np.array([s.solve(y).raw for y in Y])      # video: each frame starts from the last
    np.testing.assert_allclose(warm, B, atol=1e-6)
    s.reset()
    assert s._prev is None
    # a jump to an unrelated pose still gives the exact answer (falls back to the full start)
    s.solve(Y[0])
    far = project(head.landmark_points(B[5]), Pose(yaw=-18, pitch=-15, roll=-28, translation=np.array([4, -3, -d])), cam)
    np.testing.assert_allclose(s.solve(far).raw, B[5], atol=1e-6)


def test_animate_option_gives_the_papers_equal_point_weights():
    import argparse

    from animator.cli_animate import add_parser, solver_from_args
    ap = argparse.ArgumentParser()
    add_parser(ap.add_subparsers())
    base = ["animate", "model.aam", "source", "--out", "w.csv"]
    default, _ = solver_from_args(ap.parse_args(base), 640, 480)
    equal, _ = solver_from_args(ap.parse_args(base + ["--equal-point-weights"]), 640, 480)
    assert default.point_weights is not None and default.point_weights.min() < 1.0
    assert equal.point_weights is None
