"""Every citation in the code resolves inside the repository (docs/REFERENCES.md, docs/ERRATA.md)."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CODE = [p for d in ("lcsim_core", "station_config", "app") for p in (ROOT / d).rglob("*.py")]


def _where_column(md: str) -> set[str]:
    """Equation numbers named in the first column of the ERRATA tables ('2.5, 2.6' -> {'2.5', '2.6'})."""
    out = set()
    for line in md.splitlines():
        if line.startswith("| ") and not line.startswith("| ---"):
            out |= set(re.findall(r"\b\d+\.\d+(?:\.\d+)?\b", line.split("|")[1]))
    return out


def test_errata_citations_have_a_row():
    rows = _where_column((ROOT / "docs" / "ERRATA.md").read_text())
    cited = {}
    for p in CODE:
        for m in re.finditer(r"ERRATA((?:[ ,]+(?:and )?\d+\.\d+)+)", p.read_text()):
            for num in re.findall(r"\d+\.\d+", m.group(1)):
                cited.setdefault(num, str(p.relative_to(ROOT)))
    assert len(cited) >= 8
    missing = {n: f for n, f in cited.items() if n not in rows}
    assert not missing, f"cited in the code but not in docs/ERRATA.md: {missing}"


def test_sources_are_named_in_references_and_nothing_points_outside():
    refs = (ROOT / "docs" / "REFERENCES.md").read_text()
    text = "\n".join(p.read_text() for p in CODE)
    for name in ("thesis", "seed 001", "seed 002"):
        assert re.search(rf"\b{name}\b", text, re.IGNORECASE), name
        assert f"**{name}**" in refs, name
    assert not re.search(r"seed 00[3-9]", text)
    outside = [str(p.relative_to(ROOT)) for p in CODE if re.search(r"\.\./shared|shared ERRATA|/work/", p.read_text())]
    assert not outside, f"citations outside the repository in {outside}"
