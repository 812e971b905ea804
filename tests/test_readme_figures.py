"""Every figure of the README's headline table is held by the results file its row cites (issue 15
item 6): each number in the "jmpc" cell must equal, at the precision the README shows, a number in
one of the files named in the row's "source" cell (docs/results/*.md or *.json). A figure copied
from a scratch run, or left behind when its file was re-measured, fails here."""
import math
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
NUM = re.compile(r"(?<![\w.])(\d[\d,]*(?:\.\d+)?(?:e-?\d+)?)(?![\w.]*\d)")


def _numbers(text):
    out = []
    for tok in NUM.findall(text):
        try:
            out.append((tok, float(tok.replace(",", ""))))
        except ValueError:
            pass
    return out


def _shown_as(value, tok):
    """Whether ``value`` rounds to the README token ``tok`` (its decimals, or its significant digits in e-notation)."""
    t = tok.replace(",", "")
    if "e" in t:
        mant, exp = t.split("e")
        digits = len(mant.replace(".", "").lstrip("0")) or 1
        return value != 0 and float(f"{value:.{digits - 1}e}") == float(t)
    decimals = len(t.split(".")[1]) if "." in t else 0
    return math.isclose(round(value, decimals), float(t), rel_tol=0, abs_tol=10 ** -(decimals + 6))


def _rows():
    section = (ROOT / "README.md").read_text().split("## Results", 1)[1].split("\n## ", 1)[0]
    lines = [ln for ln in section.splitlines() if ln.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header[:2] == ["what", "jmpc"] and header[-1] == "source", header
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]]


def test_every_readme_headline_figure_is_in_its_cited_results_file():
    rows = _rows()
    assert len(rows) >= 5
    problems = []
    for cells in rows:
        what, jm, source = cells[0], cells[1], cells[-1]
        files = re.findall(r"docs/results/[\w./-]+\.(?:md|json)", source)
        assert files, f"row {what!r} cites no docs/results file"
        corpus = []
        for f in files:
            assert (ROOT / f).exists(), f"row {what!r} cites a missing file {f}"
            corpus += [v for _, v in _numbers((ROOT / f).read_text())]
        # numbers that label the workload (in the "what" cell) are not figures
        labels = {t for t, _ in _numbers(what)}
        for tok, _ in _numbers(jm):
            if tok not in labels and not any(_shown_as(v, tok) for v in corpus):
                problems.append(f"{what!r}: {tok} is not in {', '.join(files)}")
    assert not problems, "\n".join(problems)
