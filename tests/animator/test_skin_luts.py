"""Pre-integrated skin and Beckmann tables: the properties the shader relies on."""

import numpy as np
import pytest

from animator.render.skin_luts import (SKIN_PROFILE, bake_beckmann_lut, bake_diffuse_lut, beckmann_lut, beckmann_ph,
                                decode_beckmann, diffuse_lut, diffuse_lut_values)


@pytest.fixture(scope="module")
def lut():
    # small but real: 65 N.L columns (N.L = 0 is column 32) x 33 curvature rows up to 1/(2 mm)
    return bake_diffuse_lut(n_ndotl=65, n_curvature=33, r_min_mm=2.0, n_samples=129)


def test_profile_weights_sum_to_one_per_channel():
    w = np.array([row[1:] for row in SKIN_PROFILE])
    np.testing.assert_allclose(w.sum(axis=0), 1.0, atol=1e-3)


def test_flat_and_gently_curved_skin_is_lambert(lut):
    ndotl = np.linspace(-1, 1, lut.shape[1])
    lambert = np.maximum(ndotl, 0)
    np.testing.assert_allclose(lut[0], np.repeat(lambert[:, None], 3, 1), atol=1e-6)
    # r = 64 mm (the row 1 of 33 at r_min = 2 mm): a cheek, still Lambert within 1e-2
    assert np.abs(lut[1] - lambert[:, None]).max() < 1e-2
    # and a 1 m ring from the function directly
    np.testing.assert_allclose(diffuse_lut_values(ndotl, 1e-3), np.repeat(lambert[:, None], 3, 1), atol=1e-2)


def test_red_scatters_past_the_terminator_at_high_curvature(lut):
    ndotl = np.linspace(-1, 1, lut.shape[1])
    high = lut[-1]                              # r = 2 mm
    band = (ndotl > -0.35) & (ndotl < 0.05)     # just past and at the terminator
    r, g, b = high[band].T
    assert np.all(r > g) and np.all(g > b)
    assert np.all(r > np.maximum(ndotl[band], 0) + 0.02)   # light really wraps into the shadow
    # the wrap grows with curvature
    at_terminator = lut[:, np.argmin(np.abs(ndotl)), 0]
    assert np.all(np.diff(at_terminator) >= -1e-6)
    assert at_terminator[-1] > 0.1


def test_monotone_in_ndotl(lut):
    assert np.all(np.diff(lut, axis=1) >= -1e-6)
    assert lut.min() >= 0 and lut.max() <= 1 + 1e-6
    assert lut.dtype == np.float32 and lut.shape == (33, 65, 3)


def test_scattering_keeps_energy_roughly():
    # blurring max(cos, 0) around a ring preserves its integral over the ring (up to chord vs arc)
    theta = np.linspace(-np.pi, np.pi, 721)
    flat = np.maximum(np.cos(theta), 0).mean()
    for k in (0.1, 0.5):
        d = diffuse_lut_values(np.cos(theta), k, n_samples=129)
        np.testing.assert_allclose(d.mean(axis=0), flat, rtol=0.05)


def test_beckmann_is_normalised_and_peaks_at_one_over_m_squared():
    cos_a = np.linspace(0, 1, 20001)
    for m in (0.1, 0.3, 0.6):
        ph = beckmann_ph(cos_a, m)
        assert ph[-1] == pytest.approx(1 / m ** 2)
        assert np.argmax(ph) == len(ph) - 1
        # ∫ P_H cos α dω over the hemisphere = 2π ∫ P_H cos α d(cos α) = π
        integral = 2 * np.pi * np.trapezoid(ph * cos_a, cos_a)
        assert integral == pytest.approx(np.pi, rel=2e-3)


def test_beckmann_lut_round_trips_through_its_encoding():
    t = bake_beckmann_lut(n_ndoth=33, n_roughness=17, m_min=0.05)
    assert t.shape == (17, 33) and t.dtype == np.float32
    assert 0 <= t.min() and t.max() <= 1
    m = np.linspace(0.05, 1, 17)[:, None]
    ndoth = np.linspace(0, 1, 33)[None, :]
    np.testing.assert_allclose(decode_beckmann(t), beckmann_ph(ndoth, m), rtol=1e-4, atol=1e-6)


def test_luts_are_cached_without_pickle_and_rebaked_when_corrupt(tmp_path, monkeypatch):
    monkeypatch.setenv("AAM_WORKBENCH_CACHE", str(tmp_path))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    calls = []
    first = diffuse_lut(n_ndotl=17, n_curvature=9, n_samples=65, progress=lambda *a: calls.append(a))
    files = list(tmp_path.rglob("diffuse-*.npy"))
    assert len(files) == 1 and calls and calls[-1][0] == calls[-1][1]
    np.testing.assert_array_equal(np.load(files[0], allow_pickle=False), first)
    # other parameters -> another file
    diffuse_lut(n_ndotl=17, n_curvature=9, n_samples=65, r_min_mm=3.0)
    assert len(list(tmp_path.rglob("diffuse-*.npy"))) == 2
    # a truncated cache file is rebaked, not trusted
    files[0].write_bytes(files[0].read_bytes()[:100])
    again = diffuse_lut(n_ndotl=17, n_curvature=9, n_samples=65)
    np.testing.assert_array_equal(again, first)
    b = beckmann_lut(n_ndoth=9, n_roughness=5)
    np.testing.assert_array_equal(beckmann_lut(n_ndoth=9, n_roughness=5), b)


def test_luts_go_to_the_workbench_cache_folder(monkeypatch, tmp_path):
    """``$AAM_WORKBENCH_CACHE`` wins over ``$XDG_CACHE_HOME`` (animator.cache decides, not skin_luts)."""
    ours, xdg = tmp_path / "ours", tmp_path / "xdg"
    monkeypatch.setenv("AAM_WORKBENCH_CACHE", str(ours))
    monkeypatch.setenv("XDG_CACHE_HOME", str(xdg))
    beckmann_lut(n_ndoth=7, n_roughness=4)
    assert [p.parent for p in ours.rglob("beckmann-*.npy")] == [ours / "luts"]
    assert not xdg.exists()
    monkeypatch.delenv("AAM_WORKBENCH_CACHE")
    beckmann_lut(n_ndoth=7, n_roughness=4)
    assert [p.parent for p in xdg.rglob("beckmann-*.npy")] == [xdg / "aam-workbench" / "luts"]


def test_bad_parameters_raise():
    with pytest.raises(ValueError):
        bake_diffuse_lut(n_ndotl=1)
    with pytest.raises(ValueError):
        bake_beckmann_lut(m_min=0)
