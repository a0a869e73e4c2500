"""`make bench` re-gathers tests/bench/RESULTS.md from results/*.md: the hand-written sections
after the notes mark (issue notes, one-off runs) must survive it."""
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent


def _run_all():
    spec = importlib.util.spec_from_file_location("run_all", ROOT / "bench" / "run_all.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_gather_keeps_the_hand_written_sections(tmp_path):
    ra = _run_all()
    res = tmp_path / "results"
    res.mkdir()
    (res / "a.md").write_text("# A\nnew table\n")
    out = tmp_path / "RESULTS.md"
    out.write_text("# Benchmark results\n# A\nold table\n" + ra.NOTES_MARK + "\n\n# My analysis\nkept\n")
    ra._gather(res, out)
    text = out.read_text()
    assert "new table" in text and "old table" not in text
    assert text.count(ra.NOTES_MARK) == 1 and text.rstrip().endswith("# My analysis\nkept")
    ra._gather(res, out)                                # idempotent
    assert out.read_text() == text
    fresh = tmp_path / "FRESH.md"
    ra._gather(res, fresh)                              # no old file: the mark is written for later notes
    assert ra.NOTES_MARK in fresh.read_text()


def test_the_repository_results_carry_the_mark():
    ra = _run_all()
    assert ra.NOTES_MARK in (ROOT / "bench" / "RESULTS.md").read_text()
