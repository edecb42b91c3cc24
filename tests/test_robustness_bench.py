"""Keep ``benchmarks/robustness.py`` from rotting: run every part with tiny counts.

The real run (``python -m benchmarks.robustness``) does >= 10,000 fuzz cases and >= 200 kills.
"""

import json
import subprocess
import sys

from benchmarks import robustness


def test_fuzz_small_run_counts_every_case():
    r = robustness.fuzz(150, seed=3)
    assert r["cases"] == 150 == r["handled"] + r["accepted"] + r["unhandled"]
    fams = r["by_family"]
    for fam in ("pts", "pts_bare", "asf", "coco", "template", "image"):
        assert fam in fams
    assert sum(f["handled"] for f in fams.values()) > 0  # mutations really break files...
    assert sum(f["accepted"] for f in fams.values()) > 0  # ...and some still parse
    # The families this project's own readers cover must never fail unhandled.
    for fam in ("pts", "pts_bare", "asf", "coco", "template", "image"):
        assert fams[fam]["unhandled"] == 0, r["unhandled_examples"]


def test_mutators_change_their_input():
    import random

    rng = random.Random(0)
    seeds = robustness.build_seeds()
    data = seeds["pts"][0][1]
    outs = {op.__name__: op(data, rng) for op in robustness.TEXT_OPS}
    assert all(o != data for o in outs.values())
    png = dict(seeds["image"])["rgb.png"]
    big = robustness.mutate_image_header(png, rng)
    assert big[:16] == png[:16] and big[16:24] != png[16:24]  # new IHDR size with a valid CRC


def test_accepted_values_are_checked():
    """An accepted value that is invalid counts as unhandled, not accepted."""
    import numpy as np
    import pytest

    with pytest.raises(AssertionError):
        robustness._accept_pts(np.array([[np.nan, 1.0]]))
    with pytest.raises(AssertionError):
        robustness._accept_image(np.zeros((4, 4), np.uint8))


def test_command_line_prints_the_summary_last(tmp_path):
    cmd = [sys.executable, "-m", "benchmarks.robustness", "--fuzz-cases", "60", "--kill-trials", "2",
           "--rss-seconds", "0", "--open-images", "30", "--quiet", "--mem-limit-gb", "0"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=robustness.REPO)
    last = p.stdout.strip().splitlines()[-1]
    out = json.loads(last)
    for key in ("fuzz_cases", "unhandled", "kill_trials", "lost_or_corrupt", "rss_growth_mb", "open_5000_s"):
        assert key in out
    assert out["fuzz_cases"] == 60 and out["kill_trials"] == 2
    assert out["lost_or_corrupt"] == 0, out["kill_problems"]
    assert out["open_5000_s"] is None or out["open_5000_s"] > 0
    assert out["rss_growth_mb"] is None and "skipped" in out["rss"]["reason"]
    assert p.returncode == (0 if out["unhandled"] == 0 else 1)


def test_live_rss_soak_runs_and_measures():
    growth, info = robustness.live_rss(2, warmup_frames=3, train_images=12)
    # the soak must run: a crash or a missing pipeline is a failure here, not a skipped figure
    assert growth is not None, info.get("reason")
    assert info["frames"] > 3 and info["rss_end_mb"] > 0
    assert abs(growth - (info["rss_end_mb"] - info["rss_start_mb"])) < 0.11


def test_open_project_time_small():
    secs, info = robustness.open_project_time(60, n_labelled=5)
    assert secs is not None, info.get("reason")
    assert secs > 0 and info["images"] == 60 and info["counts"]["verified"] == 5
