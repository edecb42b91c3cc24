"""Crash safety, the fast CI version: SIGKILL a real saving process at random moments.

A subprocess (``benchmarks/_kill_writer.py``) keeps saving new versions of a ``.pts``, ``.asf``,
COCO file, template, project-style manifest, multi-MB binary, PNG image and ``.aam`` model through
the workbench's writers. After each kill every file must parse and
be byte-identical to the version it held before or the version being written. The 200+ trial run
lives in ``benchmarks/robustness.py``.
"""

import os

import pytest

from aam import model_io  # noqa: F401  (a broken import fails here instead of skipping)
from benchmarks import _kill_writer as kw
from labeler.recovery import RecoveryJournal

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


def test_kill_during_model_saves_loses_nothing(tmp_path):
    r = kw.run_kill_trials(8, folder=str(tmp_path), seed=99, families=("aam", "pts"))
    assert r["lost_or_corrupt"] == 0, "\n".join(r["problems"])
    assert r["versions_written"] > 0


def test_kill_during_project_saves_and_journal_appends_loses_nothing(tmp_path):
    """Project records (record + index per save) and the recovery journal (fsynced line per edit)."""
    r = kw.run_kill_trials(10, folder=str(tmp_path), seed=7, families=("project", "journal", "pts"))
    assert r["lost_or_corrupt"] == 0, "\n".join(r["problems"])
    assert r["versions_written"] > 0
    entries, damaged = RecoveryJournal(tmp_path / "proj").entries(68)
    assert len(entries) >= r["versions_written"]  # every acknowledged edit is in the journal
    assert damaged <= r["trials"]  # at most the one line each kill tore


def test_verifier_detects_a_torn_file(tmp_path, request):
    """Negative control: a truncated or foreign file must be reported, or the kill test is blind."""
    families = ("pts", "coco", "blob")
    expected = kw.Expected()
    request.addfinalizer(expected.close)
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


# ---------------------------------------------------------------------- atomic writes, directly
def test_atomic_write_keeps_the_file_mode_and_honours_umask(tmp_path, monkeypatch):
    import stat

    import aam.atomic as atomic_mod

    assert atomic_mod._UMASK == os.umask(os.umask(0o022))  # read correctly at import
    monkeypatch.setattr(atomic_mod, "_UMASK", 0o027)
    p = tmp_path / "labels.pts"
    atomic_mod.atomic_write_bytes(p, b"new")  # a new file gets 0666 & ~umask, not mkstemp's 0600
    assert stat.S_IMODE(p.stat().st_mode) == 0o640
    os.chmod(p, 0o664)  # a group-shared annotation stays group-writable after a save
    atomic_mod.atomic_write_bytes(p, b"again")
    assert stat.S_IMODE(p.stat().st_mode) == 0o664 and p.read_bytes() == b"again"


def test_atomic_write_with_the_longest_file_name(tmp_path):
    from aam.atomic import atomic_write_text

    p = tmp_path / ("a" * 251 + ".pts")  # 255 characters, the usual limit
    atomic_write_text(p, "ok")
    assert p.read_text() == "ok"


def test_failed_write_leaves_the_old_file_and_no_temp(tmp_path):
    from aam.atomic import atomic_write_bytes, atomic_write_json

    p = tmp_path / "project.json"
    atomic_write_json(p, {"v": 1})
    with pytest.raises(TypeError):
        atomic_write_bytes(p, "not bytes")  # fails inside the write
    with pytest.raises(ValueError):
        atomic_write_json(p, {"v": float("nan")})  # NaN is refused before anything is written
    assert p.read_text().strip() == '{\n "v": 1\n}'
    assert os.listdir(tmp_path) == ["project.json"]
