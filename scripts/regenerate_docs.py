#!/usr/bin/env python3
"""Regenerate every measured table and figure of the docs from crackfill's own commands.

The README and docs/ quote measurements; this script is their one source. It runs, into a
temporary folder (nothing in the checkout changes until every command has succeeded):

- ``crackfill run`` on the default station, seed 0: the README's headline block, docs/run.md's
  table, and the run figures (docs/figures/run_*.png);
- ``crackfill calibrate`` on the default station, seed 0: docs/calibration.md's Table 1 and
  fit, docs/figures/calibration.png;
- ``crackfill simulate`` (default station) and ``crackfill detect`` on the Y-branch
  specimen's frame: docs/figures/simulation.png and detection.png;
- the 3D preview of the run, photographed in Debian's chromium (docs/figures/preview_arm.png)
  when Playwright and /usr/bin/chromium are there;
- with ``--bench``: ``crackfill bench --out`` on the shipped specimens, seeds 0-2 (about 8
  minutes with ``--jobs 2`` on a 2-core machine): docs/bench.md's table; and crackfill alone
  on the hard cases of stations/hard_cases (about 2 minutes more): the README's whole-crack
  table, with the shipped specimens' crackfill rows.

A block is the text between ``<!-- generated: NAME -->`` and ``<!-- end: NAME -->`` in a page;
the script rewrites the blocks and copies the figures, then prints what changed. Run it from
the checkout with the project's environment::

    .venv/bin/python scripts/regenerate_docs.py            # run, calibration, figures
    .venv/bin/python scripts/regenerate_docs.py --bench    # and the side-by-side bench
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
FIGURES = DOCS / "figures"
CHROMIUM = Path("/usr/bin/chromium")


def crackfill(*args: str, cwd: Path) -> str:
    """Run one ``crackfill`` command with this interpreter; its stdout (stderr on failure)."""
    command = [sys.executable, "-m", "crackfill", *args]
    print("$ crackfill " + " ".join(args), flush=True)
    done = subprocess.run(command, cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"crackfill {' '.join(args)} failed ({done.returncode}):\n"
                         f"{done.stderr.strip() or done.stdout.strip()}")
    return done.stdout


def replace_block(text: str, name: str, body: str, *, where: str) -> str:
    """``text`` with the block ``name`` holding ``body``; an error if the page has none."""
    pattern = re.compile(rf"(<!-- generated: {re.escape(name)} -->\n)(.*?)(<!-- end: "
                         rf"{re.escape(name)} -->)", re.S)
    if not pattern.search(text):
        raise SystemExit(f"{where}: no block '<!-- generated: {name} -->' ... "
                         f"'<!-- end: {name} -->' to write")
    return pattern.sub(lambda m: m.group(1) + body.rstrip("\n") + "\n" + m.group(3), text)


def run_blocks(report: dict) -> dict[str, str]:
    """The README's headline and docs/run.md's table from a run's report.json."""
    fill, truth, loc, timing = (report["fill"], report["fill"]["truth"], report["localization"],
                                report["timing"])
    spill = truth["spill_mm3"] / truth["groove_volume_mm3"]
    headline = (
        f"against the simulator's true groove, {truth['open_volume_fraction']:.1%} of its volume "
        f"left open, fill error every 1 mm along it {truth['eps_mean_dense']:.3f} on average "
        f"(p95 {truth['eps_p95_dense']:.3f}), spill {spill:.1%} of the groove; crackfill's own "
        f"re-scan: fill error (paper Eq. 11) {fill['eps_mean']:.3f} on average over "
        f"{fill['n_points']} points, coverage {fill['coverage']:.1%}; laser-refined waypoints "
        f"{loc['laser_vs_truth_rms_mm']:.3f} mm RMS from the true centreline (RGB-D only "
        f"{loc['rgbd_vs_truth_rms_mm']:.2f} mm); cycle {timing['cycle_s']:.2f} s against an "
        f"ideal {timing['ideal_cycle_s']:.2f} s; capture to checked script "
        f"{timing['pipeline_s']:.2f} s (default station, seed 0).")
    headline = "\n".join(textwrap.wrap(headline, 95))
    rows = [
        ("groove volume left open (truth)", f"{truth['open_volume_fraction']:.3f}"),
        ("fill error every 1 mm along the true crack, mean / p95",
         f"{truth['eps_mean_dense']:.3f} / {truth['eps_p95_dense']:.3f}"),
        ("spill, mm^3 (share of the groove volume)",
         f"{truth['spill_mm3']:.0f} ({spill:.1%})"),
        ("true length extruded along", f"{truth['length_found_fraction']:.1%}"),
        ("fill error at the re-scanned points, mean / median / std",
         f"{fill['eps_mean']:.3f} / {fill['eps_median']:.3f} / {fill['eps_std']:.3f}"),
        ("signed fill error, mean", f"{fill['eps_signed_mean']:+.3f}"),
        ("coverage (re-scan); open past the strokes' ends, mm",
         f"{fill['coverage']:.1%}; {fill['open_past_ends_mm']:.1f}"),
        ("laser-refined / RGB-D waypoints vs truth, mm RMS",
         f"{loc['laser_vs_truth_rms_mm']:.3f} / {loc['rgbd_vs_truth_rms_mm']:.2f}"),
        ("cycle / ideal cycle, s", f"{timing['cycle_s']:.2f} / {timing['ideal_cycle_s']:.2f}"),
        ("pipeline (capture to checked script, the simulator's time left out), s",
         f"{timing['pipeline_s']:.2f}"),
        ("program lines, check errors", f"{report['script']['lines']}, "
                                        f"{report['script']['check_errors']}"),
    ]
    table = "| figure | value |\n|---|---|\n" + "".join(f"| {a} | {b} |\n" for a, b in rows)
    return {"headline": headline, "run": table}


def calibration_block(folder: Path) -> str:
    """Table 1 and the chosen model from ``crackfill calibrate --out folder``."""
    from crackfill.extrusion import ExtrusionModel

    lines = (folder / "table1.csv").read_text().splitlines()
    header, rows = lines[0].split(","), [line.split(",") for line in lines[1:] if line]
    formats = {"speed_mm_s": "{:g}", "area_mean_mm2": "{:.2f}", "area_std_mm2": "{:.2f}",
               "n": "{:.0f}", "flow_mm3_s": "{:.1f}"}
    table = ("| " + " | ".join(header) + " |\n|" + "---:|" * len(header) + "\n"
             + "".join("| " + " | ".join(formats.get(h, "{}").format(float(v))
                                          for h, v in zip(header, r)) + " |\n"
                       for r in rows))
    model = ExtrusionModel.load(folder / "model.json")
    return table + f"\nChosen: {model.describe()}.\n"


def bench_block(bench: dict) -> str:
    """docs/bench.md's table: each method's mean over the seeds, per specimen (crackfill's
    and the paper's adaptive runs with the truth's figures, the fixed speeds' eps)."""
    runs = [r for r in bench["runs"] if r.get("eps_mean") is not None]
    methods = list(dict.fromkeys(r["method"] for r in bench["runs"]))

    def mean(rows, get):
        values = [get(r) for r in rows]
        return sum(values) / len(values) if values else float("nan")

    def cell(rows, full: bool) -> str:
        if not rows:
            return "failed"
        eps = f"{mean(rows, lambda r: r['eps_mean']):.3f}"
        if not full:
            return eps
        return " / ".join([eps, f"{mean(rows, lambda r: r['truth']['eps_mean_dense']):.3f}",
                           f"{mean(rows, lambda r: r['truth']['open_volume_fraction']):.3f}",
                           f"{mean(rows, lambda r: r['cycle_s']):.1f}"])

    full = {m: not m.endswith("mm/s") for m in methods}
    out = ("| specimen | " + " | ".join(f"{m} eps / dense / open / cycle s" if full[m]
                                        else f"{m} eps" for m in methods)
           + " |\n|---|" + "---|" * len(methods) + "\n")
    for s in dict.fromkeys(r["specimen"] for r in bench["runs"]):
        out += f"| {s} | " + " | ".join(
            cell([r for r in runs if r["specimen"] == s and r["method"] == m], full[m])
            for m in methods) + " |\n"
    summary = bench.get("summary", {})
    out += "\n" + ", ".join(f"`{k}` {v:.3f}" if isinstance(v, float) else f"`{k}` {v}"
                            for k, v in summary.items() if not isinstance(v, (dict, list))) + "\n"
    return out


#: The whole-crack targets (issue 16's done-when), per specimen over seeds 0-2: each
#: column's key in a bench run, how the seeds combine, and the target.
TRUTH_COLUMNS = (
    ("eps mean", lambda r: r["eps_mean"], "mean", 0.10, "{:.3f}"),
    ("dense eps", lambda r: r["truth"]["eps_mean_dense"], "mean", 0.15, "{:.3f}"),
    ("open volume", lambda r: r["truth"]["open_volume_fraction"], "mean", 0.02, "{:.3f}"),
    ("spill % of groove", lambda r: 100 * r["truth"]["spill_mm3"]
     / r["truth"]["groove_volume_mm3"], "worst", 1.0, "{:.2f}"),
    ("laser vs truth mm", lambda r: r["laser_vs_truth_rms_mm"], "worst", 0.3, "{:.3f}"),
    ("cycle / ideal", lambda r: r["cycle_s"] / r["ideal_cycle_s"], "worst", 1.1, "{:.3f}"),
)


#: The touch-up's targets (issue 20's done-when), per specimen over seeds 0-2, after the
#: touch-up: every run within them (worst), and the rounds that laid paste.
TOUCH_UP_COLUMNS = (
    ("open volume", lambda r: r["truth"]["open_volume_fraction"], "worst", 0.005, "{:.3f}"),
    ("dense eps", lambda r: r["truth"]["eps_mean_dense"], "worst", 0.08, "{:.3f}"),
    ("total cycle / ideal", lambda r: r["cycle_s"] / r["ideal_cycle_s"], "worst", 1.25,
     "{:.3f}"),
    ("runs touched up", lambda r: sum(1 for x in r["rounds"][1:] if x["ran"]), "sum", None,
     "{:d}"),
)


def truth_block(runs: list[dict], method: str = "crackfill adaptive",
                columns=TRUTH_COLUMNS) -> str:
    """The README's whole-crack table: ``method``'s runs on every specimen against the
    targets (mean, worst or sum over the seeds, as each column says; **bold**: over
    target)."""
    mine = [r for r in runs if r["method"] == method]
    out = ("| specimen | " + " | ".join(f"{name} ({how}" + (f", <= {target:g})" if target
                                                            else ")")
                                        for name, _, how, target, _ in columns)
           + " | runs failed |\n|---|" + "---|" * (len(columns) + 1) + "\n")

    def reasons(rows, key):
        """The distinct reasons of the rows' ``error`` or ``skipped`` messages."""
        return ", ".join(sorted({r[key].split(" (")[0].split(";")[0]
                                 for r in rows if r.get(key)}))

    for spec in dict.fromkeys(r["specimen"] for r in mine):
        rows = [r for r in mine if r["specimen"] == spec]
        done = [r for r in rows if r.get("truth")]
        cells = []
        for _, get, how, target, fmt in columns:
            values = [get(r) for r in done]
            if not values:
                cells.append("-")
                continue
            value = {"mean": sum(values) / len(values), "sum": sum(values)}.get(how,
                                                                               max(values))
            text = fmt.format(value)
            cells.append(f"**{text}**" if target is not None and value > target else text)
        failed = sum(1 for r in rows if r.get("error"))
        skipped = sum(1 for r in rows if r.get("skipped"))
        cell = f"{failed} ({reasons(rows, 'error')})" if failed else "0"
        if skipped:
            cell += f"; {skipped} skipped by the setting ({reasons(rows, 'skipped')})"
        cells.append(cell)
        out += f"| {spec} | " + " | ".join(cells) + " |\n"
    return out


def preview_shot(html: Path, png: Path) -> bool:
    """A screenshot of the preview at mid-program; False where no browser can be driven."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return False
    if not CHROMIUM.exists():
        return False
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM),
                                    args=["--enable-unsafe-swiftshader", "--use-angle=swiftshader"])
        try:
            page = browser.new_context(offline=True, viewport={"width": 1280, "height": 760}
                                       ).new_page()
            page.goto(html.as_uri())
            page.wait_for_function("document.body.dataset.ready === '1'", timeout=60_000)
            duration = page.evaluate("window.crackfillPreview.duration")
            page.locator("#slider").fill(f"{0.45 * duration:.3f}")
            page.wait_for_timeout(300)
            page.screenshot(path=str(png))
        finally:
            browser.close()
    return True


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bench", action="store_true", help="also run the side-by-side bench")
    parser.add_argument("--jobs", type=int, default=2, help="processes for the bench (2)")
    args = parser.parse_args(argv)
    pages: dict[Path, str] = {}

    def block(page: Path, name: str, body: str):
        pages[page] = replace_block(pages.get(page, page.read_text()), name, body,
                                    where=str(page.relative_to(ROOT)))

    figures: dict[str, Path] = {}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        crackfill("run", "--out", "run", cwd=tmp)      # "run/fill.script" in the preview's title
        report = json.loads((tmp / "run" / "report.json").read_text())
        blocks = run_blocks(report)
        block(ROOT / "README.md", "headline", blocks["headline"])
        block(DOCS / "run.md", "run", blocks["run"])
        for name in ("fill_truth", "fill_error", "profiles", "path_speed"):
            figures[f"run_{name}.png"] = tmp / "run" / f"{name}.png"
        if preview_shot(tmp / "run" / "preview.html", tmp / "preview_arm.png"):
            figures["preview_arm.png"] = tmp / "preview_arm.png"
        else:
            print("preview: no Playwright or /usr/bin/chromium: docs/figures/preview_arm.png kept")
        crackfill("calibrate", "--out", str(tmp / "cal"), cwd=ROOT)
        block(DOCS / "calibration.md", "calibration", calibration_block(tmp / "cal"))
        figures["calibration.png"] = tmp / "cal" / "calibration.png"
        crackfill("simulate", "--out", str(tmp / "sim"), cwd=ROOT)
        figures["simulation.png"] = tmp / "sim" / "simulation.png"
        crackfill("simulate", "--specimen", "y_branch", "--out", str(tmp / "y"), cwd=ROOT)
        crackfill("detect", str(tmp / "y" / "frame_rgb.png"), "--depth",
                  str(tmp / "y" / "frame_depth.png"), "--intrinsics",
                  str(tmp / "y" / "frame_intrinsics.json"), "--pose",
                  str(tmp / "y" / "frame_pose.txt"), "--out", str(tmp / "det"), cwd=ROOT)
        figures["detection.png"] = tmp / "det" / "overlay.png"
        if args.bench:
            said = crackfill("bench", "--out", str(tmp / "bench"), "--jobs", str(args.jobs),
                             cwd=ROOT)
            print(said.strip().splitlines()[-1])        # "wrote .../bench.json in N s"
            bench = json.loads((tmp / "bench" / "bench.json").read_text())
            block(DOCS / "bench.md", "bench", bench_block(bench))
            said = crackfill("bench", "--out", str(tmp / "hard"), "--specimens",
                             "stations/hard_cases", "--methods", "crackfill", "touch-up",
                             "--jobs",
                             str(args.jobs), cwd=ROOT)
            print(said.strip().splitlines()[-1])
            hard = json.loads((tmp / "hard" / "bench.json").read_text())
            block(ROOT / "README.md", "truth", truth_block(bench["runs"] + hard["runs"]))
            block(DOCS / "touch_up.md", "touch-up",
                  truth_block(bench["runs"] + hard["runs"], "crackfill touch-up",
                              TOUCH_UP_COLUMNS))
        # every command succeeded: write the pages and the figures
        for page, text in pages.items():
            if page.read_text() != text:
                page.write_text(text)
                print(f"wrote {page.relative_to(ROOT)}")
        for name, source in figures.items():
            target = FIGURES / name
            if not target.exists() or target.read_bytes() != source.read_bytes():
                shutil.copyfile(source, target)
                print(f"wrote {target.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
