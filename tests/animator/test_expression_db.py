"""The expression database: GPA means per basic action, rig-derived databases, files."""

import json

import numpy as np
import pytest

from aam.errors import ModelError
from animator.rig.actions import ACTIONS
from aam.procrustes import generalised_procrustes, similarity_align
from animator.solve.expression_db import ExpressionDatabase
from animator.solve.solver import WeightSolver


def random_similarity(shape, rng):
    a = rng.uniform(80, 250) * np.exp(1j * rng.uniform(-0.6, 0.6))
    t = complex(rng.uniform(100, 500), rng.uniform(100, 400))
    z = (shape[:, 0] + 1j * shape[:, 1]) * a + t
    return np.stack([z.real, z.imag], -1)


def rig_like_means(seed=0, n=40):
    rng = np.random.default_rng(seed)
    s0 = rng.normal(size=(n, 2))
    deltas = np.zeros((6, n, 2))
    for i in range(6):  # local deltas, like real actions (a few points move)
        idx = rng.choice(n, 8, replace=False)
        deltas[i, idx] = 0.3 * rng.normal(size=(8, 2))
    return np.concatenate([s0[None], s0[None] + deltas])


def test_gpa_aligns_similar_copies():
    rng = np.random.default_rng(0)
    base = rng.normal(size=(20, 2))
    shapes = np.stack([random_similarity(base, rng) for _ in range(10)])
    aligned, mean = generalised_procrustes(shapes, size="rms")  # the expression database's frame
    np.testing.assert_allclose(aligned, np.broadcast_to(aligned[0], aligned.shape), atol=1e-9)
    np.testing.assert_allclose(mean.mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(np.sqrt((mean ** 2).sum(1).mean()), 1)
    # the AAM's frame is the same alignment at unit Frobenius norm: sqrt(N) smaller
    aligned_n, mean_n = generalised_procrustes(shapes)
    np.testing.assert_allclose(mean_n * np.sqrt(len(base)), mean, atol=1e-9)
    np.testing.assert_allclose(aligned_n * np.sqrt(len(base)), aligned, atol=1e-9)
    a, _ = similarity_align(base, mean)
    np.testing.assert_allclose(a, mean, atol=1e-9)


def test_from_tagged_recovers_action_means():
    rng = np.random.default_rng(1)
    means = rig_like_means(1)
    tagged = []
    for k, action in enumerate(ACTIONS):
        for _ in range(12 if k == 0 else 6):
            tagged.append((random_similarity(means[k] + 0.005 * rng.normal(size=means[k].shape), rng), action))
    db = ExpressionDatabase.from_tagged(tagged, template="synthetic")
    assert db.counts == (12, 6, 6, 6, 6, 6, 6)
    np.testing.assert_allclose(db.s0.mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(np.sqrt((db.s0 ** 2).sum(1).mean()), 1)
    # each mean shape, compared in the database frame, matches the true one up to the noise
    for k in range(7):
        true_k = similarity_align(means[k], db.mean_shapes[k])[0]
        assert np.abs(true_k - db.mean_shapes[k]).max() < 0.02
    # a solver on the tagged database reads a pure action back as that action
    s = WeightSolver(db)
    for k in range(1, 7):
        b = s.solve_raw(random_similarity(means[k], rng))
        assert abs(b[k - 1] - 1) < 0.1 and np.delete(b, k - 1).max() < 0.1


def test_from_tagged_errors():
    rng = np.random.default_rng(2)
    means = rig_like_means(2)
    ok = [(m, a) for m, a in zip(means, ACTIONS)]
    with pytest.raises(ModelError, match="unknown basic action"):
        ExpressionDatabase.from_tagged(ok + [(means[0], "wink")])
    with pytest.raises(ModelError, match="too few tagged examples for: smile"):
        ExpressionDatabase.from_tagged([x for x in ok if x[1] != "smile"])
    with pytest.raises(ModelError, match="same N"):
        ExpressionDatabase.from_tagged(ok + [(means[0][:10], "normal")])
    with pytest.raises(ModelError, match="no tagged shapes"):
        ExpressionDatabase.from_tagged([])
    with pytest.raises(ModelError, match="mean shapes"):
        ExpressionDatabase(np.zeros((3, 10, 2)))


def test_from_head_deltas_match_the_rig(head):
    db = ExpressionDatabase.from_head(head)
    assert db.n_points == 68 and db.template == "ibug68"
    X0, D = head.landmark_points(), head.landmark_deltas()
    # frontal orthographic view: x right, y down, one scale for all actions
    scale = db.s0[45, 0] - db.s0[36, 0]
    scale /= X0[45, 0] - X0[36, 0]
    np.testing.assert_allclose(db.deltas[..., 0], scale * D[..., 0], atol=1e-12)
    np.testing.assert_allclose(db.deltas[..., 1], -scale * D[..., 1], atol=1e-12)
    b = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    np.testing.assert_allclose(db.synthesize(b), db.s0 + np.tensordot(b, db.deltas, 1))
    np.testing.assert_allclose(db.synthesize(np.r_[1.0, b]), db.synthesize(b))
    # image orientation: the subject's right eye on the image's left, chin below the eyes
    assert db.s0[36, 0] < db.s0[45, 0] and db.s0[8, 1] > db.s0[36, 1]


@pytest.mark.parametrize("ext", [".json", ".npz"])
def test_round_trip(tmp_path, ext):
    db = ExpressionDatabase(rig_like_means(3), counts=[5] * 7, source="unit test", template="x")
    p = tmp_path / ("db" + ext)
    db.save(p)
    db2 = ExpressionDatabase.load(p)
    np.testing.assert_array_equal(db2.mean_shapes, db.mean_shapes)
    assert (db2.counts, db2.source, db2.template) == (db.counts, db.source, db.template)


def test_load_errors(tmp_path):
    db = ExpressionDatabase(rig_like_means(4))
    p = tmp_path / "db.json"
    db.save(p)
    d = json.loads(p.read_text())
    for change, match in [({"format": "other"}, "not an expression database"),
                          ({"version": 99}, "version 99"),
                          ({"actions": ["normal", "smile"]}, "basic actions differ"),
                          ({"mean_shapes": [[1, 2]]}, "bad expression database: expression database needs"),
                          ({"mean_shapes": [[[1, 2]], [[1]]]}, "rectangular nested list"),
                          ({"mean_shapes": "abc"}, "rectangular nested list"),
                          ({"counts": [1, "2"]}, "'counts' must be"),
                          ({"source": 5}, "'source' and 'template'")]:
        bad = dict(d, **change)
        q = tmp_path / "bad.json"
        q.write_text(json.dumps(bad))
        with pytest.raises(ModelError, match=match) as e:
            ExpressionDatabase.load(q)
        assert "bad.json" in str(e.value)
    q = tmp_path / "trunc.npz"
    db.save(q)
    q.write_bytes(q.read_bytes()[:50])
    with pytest.raises(ModelError, match="trunc.npz"):
        ExpressionDatabase.load(q)
    with pytest.raises(ModelError, match="cannot read"):
        ExpressionDatabase.load(tmp_path / "missing.json")
