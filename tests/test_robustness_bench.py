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
           "--rss-seconds", "0", "--open-images", "30", "--quiet", "--mem-limit-gb", "0",
           "--full-disk-trials", "12", "--readonly-trials", "2", "--two-instance-trials", "2"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=robustness.REPO)
    last = p.stdout.strip().splitlines()[-1]
    out = json.loads(last)
    for key in ("fuzz_cases", "unhandled", "kill_trials", "lost_or_corrupt", "rss_growth_mb", "open_5000_s",
                "full_disk_trials", "full_disk_lost_or_corrupt", "readonly_trials", "two_instance_trials",
                "two_instance_lost_updates"):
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


def test_hostile_saves_lose_nothing():
    """Issue 17: full disk (tmpfs), read-only / vanished folder, two instances on one project."""
    from benchmarks import _hostile

    fd = _hostile.full_disk_trials(40, seed=1)
    if "skipped" not in fd:
        assert fd["trials"] == 40 and fd["failed_saves"] > 0 and fd["saved"] > 0, fd
        assert fd["lost_or_corrupt"] == 0 and fd["unreported"] == 0, fd["problems"]
        # an unsaved edit missing from the journal only after a journal write failed (and was reported)
        assert fd["journal_missing"] == 0 or fd["journal_failed"] > 0
        assert fd["resaved_after_freeing"] > 0
    else:
        assert "mount" in fd["skipped"]
    ro = _hostile.readonly_trials(6, seed=1)
    if "skipped" not in ro:
        assert ro["trials"] == 6 and ro["lost_or_corrupt"] == 0 and ro["unreported"] == 0, ro["problems"]
    ti = _hostile.two_instance_trials(5, seed=1)
    assert ti["trials"] == 5 and ti["lost_updates"] == 0, ti["problems"]
    assert ti["second_writer_refused"] == 5 and ti["conflicts_refused"] == 5 and ti["stale_locks_taken_over"] >= 1
