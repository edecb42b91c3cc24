"""Crash safety, the fast CI version: SIGKILL a real saving process at random moments.

A subprocess (``benchmarks/_kill_writer.py``) keeps saving new versions of a ``.pts``, ``.asf``,
COCO file, template, project-style manifest, multi-MB binary, PNG image (and ``.aam`` model once
``aam.model_io`` exists) through the workbench's writers. After each kill every file must parse and
be byte-identical to the version it held before or the version being written. The 200+ trial run
lives in ``benchmarks/robustness.py``.
"""

import os

import pytest

from benchmarks import _kill_writer as kw

pytestmark = pytest.mark.skipif(not hasattr(__import__("signal"), "SIGKILL"), reason="needs POSIX SIGKILL")


def test_kill_during_saves_loses_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("AAM_KILL_SCALE", "0.3")  # smaller files: quicker rounds on a busy CI machine
    families = kw.BASE_FAMILIES  # .aam has its own, smaller trial below (training the seed costs time)
    r = kw.run_kill_trials(20, folder=str(tmp_path), seed=1234, families=families)
    assert r["trials"] == 20
    assert r["lost_or_corrupt"] == 0, "\n".join(r["problems"])
    # The trials must actually have cut saves short, or they prove nothing.
    assert r["torn_rounds"] + r["stale_temp_files"] > 0
    assert r["versions_written"] > 0
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]


@pytest.mark.skipif(not kw.have_model_io(), reason="aam.model_io (save_aam/load_aam) not written yet")
def test_kill_during_model_saves_loses_nothing(tmp_path):
    r = kw.run_kill_trials(8, folder=str(tmp_path), seed=99, families=("aam", "pts"))
    assert r["lost_or_corrupt"] == 0, "\n".join(r["problems"])
    assert r["versions_written"] > 0


def test_verifier_detects_a_torn_file(tmp_path):
    """Negative control: a truncated or foreign file must be reported, or the kill test is blind."""
    families = ("pts", "coco", "blob")
    expected = kw.Expected()
    for fam in families:
        kw.write_version(fam, str(tmp_path), 5)
    held = {fam: 5 for fam in families}
    found, problems = kw.verify_folder(str(tmp_path), families, expected, held, None, 6)
    assert problems == [] and found == {"pts": 5, "coco": 5, "blob": 5}

    coco = tmp_path / kw.FILE_NAMES["coco"]
    coco.write_bytes(coco.read_bytes()[:-100])          # torn write
    kw.write_version("pts", str(tmp_path), 9)            # a version that is neither old nor new
    blob = tmp_path / kw.FILE_NAMES["blob"]
    data = bytearray(blob.read_bytes())
    data[len(data) // 2] ^= 1                             # one flipped bit in 3 MB
    blob.write_bytes(bytes(data))
    found, problems = kw.verify_folder(str(tmp_path), families, expected, held, None, 6)
    assert found == {}
    assert len(problems) == 3
    assert any(p.startswith("coco: does not parse") for p in problems)
    assert any(p.startswith("pts: is neither") for p in problems)
    assert any(p.startswith("blob: is neither") for p in problems)
