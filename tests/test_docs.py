"""The docs hold together: every relative link leads to a file, every generated block is one
scripts/regenerate_docs.py writes, and the README stays a newcomer's page."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _regenerate():
    spec = importlib.util.spec_from_file_location("regenerate_docs",
                                                  ROOT / "scripts" / "regenerate_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_leads_to_a_file(page):
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)   # not inside code blocks
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if target.startswith(("http://", "https://", "mailto:", "#")):
            continue
        path = (page.parent / target.split("#")[0]).resolve()
        assert path.exists(), f"{page.relative_to(ROOT)}: link to {target}: no such file"


def test_the_generated_blocks_are_the_scripts():
    written = {"headline": "README.md", "run": "docs/run.md",
               "calibration": "docs/calibration.md", "bench": "docs/bench.md",
               "truth": "README.md", "touch-up": "docs/touch_up.md"}
    found = {}
    for page in PAGES:
        text = re.sub(r"`[^`\n]*`", "", page.read_text())      # not the ones quoted in prose
        for name in re.findall(r"<!-- generated: (\S+) -->", text):
            found[name] = str(page.relative_to(ROOT))
            assert f"<!-- end: {name} -->" in text, (page, name)
    assert found == written
    source = (ROOT / "scripts" / "regenerate_docs.py").read_text()
    for name in written:
        assert f'"{name}"' in source


def test_a_block_is_rewritten_and_a_missing_one_is_named():
    regenerate = _regenerate()
    text = "a\n<!-- generated: x -->\nold\n<!-- end: x -->\nb\n"
    assert regenerate.replace_block(text, "x", "new\n", where="p.md") == (
        "a\n<!-- generated: x -->\nnew\n<!-- end: x -->\nb\n")
    with pytest.raises(SystemExit, match="p.md: no block '<!-- generated: y -->'"):
        regenerate.replace_block(text, "y", "new", where="p.md")


def test_the_readme_is_a_newcomers_page():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 150
    # exactly the two set-up commands, the install and the tests, as .ci/run runs them
    setup = re.search(r"## Set up\n.*?```\n(.*?)```", text, re.S).group(1).strip().splitlines()
    ci = (ROOT / ".ci" / "run").read_text()
    assert len(setup) == 2 and setup[0] in ci and setup[1].split(" ")[0] + " -m pytest" in ci
    assert "crackfill run --out" in text


def test_the_whole_crack_table_marks_what_misses_its_target_and_counts_failed_and_skipped_runs():
    regenerate = _regenerate()
    truth = {"eps_mean_dense": 0.05, "open_volume_fraction": 0.01, "spill_mm3": 5.0,
             "groove_volume_mm3": 1000.0}
    run = {"method": "crackfill adaptive", "specimen": "a", "eps_mean": 0.05, "truth": truth,
           "laser_vs_truth_rms_mm": 0.1, "cycle_s": 10.0, "ideal_cycle_s": 10.0}
    runs = [run, dict(run, eps_mean=0.25, cycle_s=12.0),
            dict(run, specimen="b", truth=None, eps_mean=None,
                 skipped="plan: every chosen crack is a hairline (see the warnings): ..."),
            dict(run, specimen="b", truth=None, eps_mean=None,
                 error="laser: no crack under the line; ..."),
            dict(run, method="paper adaptive", specimen="c")]
    table = regenerate.truth_block(runs).splitlines()
    assert len(table) == 4                         # header, rule, a, b: not the paper's runs
    a = table[2].split(" | ")
    assert a[1] == "**0.150**"                     # eps mean over the seeds, over 0.10
    assert a[4] == "0.50"                          # spill: the worst seed, % of the groove
    assert a[6] == "**1.200**"                     # cycle / ideal: the worst seed
    assert table[3].endswith("| 1 (laser: no crack under the line); 1 skipped by the setting "
                             "(plan: every chosen crack is a hairline) |")
