"""The README's library example (between <!-- example:plan --> markers) runs and plans a night."""
from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def readme_block() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- example:plan -->\s*```python\n(.*?)```\s*<!-- /example:plan -->", text, re.S)
    assert m, "README.md has no ```python block between <!-- example:plan --> and <!-- /example:plan -->"
    return m.group(1)


def test_readme_example_runs_and_matches_docs_copy():
    code = readme_block()
    assert code.strip() == (ROOT / "docs" / "readme_example.py").read_text(encoding="utf-8").strip()
    assert len(code.strip().splitlines()) <= 14
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "README.md:example:plan", "exec"), {"__name__": "readme_example"})
    lines = out.getvalue().splitlines()
    # GOES 16 is above 15 deg all night at POGS in June, clear of the Moon in that night
    assert lines[0].startswith("GOES 16 2024-06-17 03:16 to 2024-06-17 10:4")
    assert lines[-1].startswith("observable - elements")
