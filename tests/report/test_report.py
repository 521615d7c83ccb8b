"""Report layer: loading runs (single and Hydra multirun), comparison table, Markdown, plots,
the per-cell summary and report.html (parsed, and rendered by headless Chromium)."""

import base64
import html
import json
import math
import os
import re
import shutil
import struct
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tacmc import report
from tacmc import results as R
from tacmc.report import html as report_html
from tacmc.units import ARCMIN, ARCSEC

GROUPS = ["dv", "mu", "theta_dot"]
NAMES = R.quantity_names(GROUPS)


def _make_run(run_dir, cell, n=6, t=5, scale=1.0, seed=0, n_diverged=1, nees=True):
    """A synthetic complete run; final errors of mu in arcmin are ``scale * (1..n)``."""
    rng = np.random.default_rng(seed)
    q = len(NAMES)
    t_s = np.linspace(0.0, 40.0, t)
    err = rng.normal(size=(n, t, q)) * ARCMIN
    sig = np.full((n, t, q), 0.5 * ARCMIN)
    diverged = np.zeros(n, dtype=bool)
    diverged[n - n_diverged :] = True
    err[diverged] = 1e3  # garbage, must never show up in statistics
    final = err[:, -1, :].copy()
    final[:, 3:6] = (scale * np.arange(1, n + 1) * ARCMIN)[:, None]  # mu
    final[:, 6:9] = (scale * np.arange(1, n + 1) * ARCSEC)[:, None]  # theta_dot, arcsec/s
    final[:, 0:3] = (scale * np.arange(1, n + 1) * 0.01)[:, None]  # dv, m/s
    final[diverged] = 1e3
    conv = np.tile(np.arange(n, dtype=float)[:, None] * 10.0, (1, q))
    conv[0] = np.nan  # realisation 0 never converged
    real = R.realisations_table(
        final, sig[:, -1, :], conv, diverged, np.arange(n), 7 + np.arange(n), NAMES, cell
    )
    stats = R.ensemble_stats(err, sig, ~diverged)
    nees_d = None
    if nees:
        nees_d = R.nees_summary(rng.chisquare(3, size=(n, t)), ~diverged, dof=3)
    ts = R.timeseries_table(t_s, stats, NAMES, cell, nees=nees_d)
    prov = R.provenance(n, 3.5 + seed, {"config_hash": f"hash{seed}"})
    R.write_run(run_dir, real, ts, prov)
    (run_dir / ".hydra").mkdir(exist_ok=True)
    (run_dir / ".hydra" / "overrides.yaml").write_text(f"- filter={cell['filter']}\n")
    return real, ts


@pytest.fixture
def multirun(tmp_path):
    """Fake Hydra multirun layout: multirun/<date>/<time>/<job number>/ ."""
    root = tmp_path / "multirun" / "2024-05-01" / "12-00-00"
    root.mkdir(parents=True)
    (root / "multirun.yaml").write_text("hydra: {}\n")
    base = {"scenario": "paper", "matching": "vel_att", "lever_arm_compensation": True}
    _make_run(root / "0", {**base, "filter": "kf"}, scale=1.0, seed=0)
    _make_run(root / "1", {**base, "filter": "ukf"}, scale=2.0, seed=1)
    # a killed job: files present but the manifest does not match -> skipped
    _make_run(root / "2", {**base, "filter": "ekf"}, seed=2)
    with open(root / "2" / R.TIMESERIES_FILE, "ab") as f:
        f.write(b"junk")
    return tmp_path / "multirun"


def test_display_units():
    assert report.display_unit("mu_x") == ("arcmin", ARCMIN)
    assert report.display_unit("phi_z") == ("arcmin", ARCMIN)
    assert report.display_unit("theta_y") == ("arcmin", ARCMIN)
    assert report.display_unit("theta_dot_y") == ("arcsec/s", ARCSEC)
    assert report.display_unit("dv_x") == ("m/s", 1.0)
    assert report.display_unit("mu_x", unit="arcsec")[0] == "arcsec"
    with pytest.raises(ValueError, match="unit"):
        report.display_unit("mu_x", unit="furlong")


def test_load_multirun_skips_incomplete(multirun):
    with pytest.warns(UserWarning, match="incomplete"):
        real, ts = report.load(multirun)
    assert sorted(real["filter"].unique()) == ["kf", "ukf"]
    assert sorted(ts["filter"].unique()) == ["kf", "ukf"]
    assert real["run_dir"].nunique() == 2
    assert len(real) == 2 * 6 * len(NAMES)
    assert report.varying_columns(real) == ["filter"]
    assert set(report.cell_columns(real)) == {
        "scenario",
        "matching",
        "lever_arm_compensation",
        "filter",
    }
    # a list of single run dirs works too, and the same run given twice is loaded once
    run0 = multirun / "2024-05-01" / "12-00-00" / "0"
    real0, _ = report.load([run0, run0])
    assert set(real0["filter"]) == {"kf"} and len(real0) == 6 * len(NAMES)
    with pytest.raises(FileNotFoundError):
        report.load(multirun / "nope")
    empty = multirun.parent / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="no complete run"):
        report.load(empty)


def test_comparison_table_known_values(tmp_path):
    n = 6
    real, _ = _make_run(tmp_path / "r", {"filter": "kf", "scenario": "paper"}, n=n)
    real = real.copy()
    tab = report.comparison_table(real, ["filter"])
    assert list(tab.columns) == ["filter", *report.COMPARISON_COLUMNS]
    assert tab["quantity"].tolist() == NAMES  # state order kept
    used = np.arange(1, n)  # realisation n-1 diverged: excluded
    for q, unit in [("mu_x", "arcmin"), ("theta_dot_z", "arcsec/s"), ("dv_y", "m/s")]:
        row = tab.set_index("quantity").loc[q]
        k = 0.01 if unit == "m/s" else 1.0
        assert row["unit"] == unit
        assert row["rms"] == pytest.approx(k * math.sqrt(np.mean(used**2.0)))
        assert row["median_abs"] == pytest.approx(k * 3.0)
        assert row["p95_abs"] == pytest.approx(k * (4 + 0.8 * 1))  # linear: h = 4 * 0.95 = 3.8
        assert row["diverged"] == 1 and row["n"] == n
        assert row["n_converged"] == n - 2  # realisation 0 never, n-1 diverged
        # convergence times of the used realisations: never(=inf), 10, 20, 30, 40 -> 30
        assert row["conv_median_s"] == pytest.approx(30.0)
    row = tab.set_index("quantity").loc["mu_y"]
    assert row["sigma_rms"] == pytest.approx(0.5)
    # two cells, sorted by the cell key
    other = real.assign(filter="akf")
    both = report.comparison_table(pd.concat([real, other]), ["filter"])
    assert both["filter"].tolist() == ["akf"] * len(NAMES) + ["kf"] * len(NAMES)
    one = report.comparison_table(real, [])
    assert list(one.columns) == list(report.COMPARISON_COLUMNS) and len(one) == len(NAMES)
    with pytest.raises(ValueError, match="nope"):
        report.comparison_table(real, ["nope"])


def test_comparison_table_all_diverged_gives_nan():
    real = R.realisations_table(
        np.ones((2, 3)),
        np.ones((2, 3)),
        np.ones((2, 3)),
        [True, True],
        [0, 1],
        0,
        ["mu_x", "mu_y", "mu_z"],
        {"filter": "kf"},
    )
    tab = report.comparison_table(real, ["filter"])
    assert tab["rms"].isna().all() and (tab["diverged"] == 2).all() and (tab["n"] == 2).all()


def test_to_markdown_format():
    df = pd.DataFrame(
        {"name": ["a|b", "c"], "x": [1.23456789, math.nan], "n": [3, 4], "ok": [True, False]}
    )
    md = report.to_markdown(df)
    lines = md.strip().split("\n")
    assert lines[0] == "| name | x | n | ok |"
    assert lines[1] == "|:---|---:|---:|:---|"
    assert lines[2] == "| a\\|b | 1.235 | 3 | true |"
    assert lines[3] == "| c |  | 4 | false |"
    assert report.to_markdown(pd.DataFrame({"v": [math.inf]}), floatfmt=".2f").split("\n")[2] == (
        "| inf |"
    )


def test_never_is_printed_for_inf_and_nan_times():
    df = pd.DataFrame({"quantity": ["mu_x", "mu_y", "mu_z"],
                       "rms": [1.0, math.inf, 2.0],
                       "conv_median_s": [12.5, math.inf, math.nan],
                       "settling_s": [math.nan, 3.0, math.inf]})
    rows = report.to_markdown(df).strip().split("\n")[2:]
    assert rows == ["| mu_x | 1 | 12.5 | never |",
                    "| mu_y | inf | never | 3 |",
                    "| mu_z | 2 | never | never |"]
    assert "inf" not in report.to_markdown(df[["conv_median_s"]])
    assert report.fmt_time(math.inf) == "never" and report.fmt_time(7.0) == "7"


def test_three_significant_digits():
    cases = {8.9: "8.90", 10.34: "10.3", 1234.0: "1230", 0.012345: "0.0123", 9.996: "10.0",
             0.0954: "0.0954", -2.0: "-2.00", 0.0: "0", 1.5e-5: "1.50e-05", 3: "3",
             math.nan: "", "kf": "kf", True: "true"}
    for v, want in cases.items():
        assert report_html.fmt_sig(v) == want, v


def test_plot_envelopes_subset(tmp_path):
    _, ts = _make_run(tmp_path / "r", {"filter": "kf"}, nees=False)
    out = tmp_path / "plots"
    paths = report.plot_envelopes(ts, out, ["filter"], quantities=["mu_x", "mu_y", "mu_z"])
    assert [p.name for p in paths] == ["envelope_mu.png"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="quantities"):
        report.plot_envelopes(ts, out, ["filter"], quantities=["phi_x"])


def test_write_report_over_multirun(multirun, tmp_path):
    out = tmp_path / "rep"
    with pytest.warns(UserWarning, match="incomplete"):
        path = report.write_report(multirun, out)
    text = path.read_text()
    assert path == out / "report.md"
    table_rows = [ln for ln in text.splitlines() if ln.startswith("| ")]
    # first the one-row-per-cell table, then every quantity
    assert table_rows[0].startswith("| filter | mu_x rms / σ | mu_y rms / σ |")
    assert [ln.split(" | ")[0] for ln in table_rows[1:3]] == ["| kf", "| ukf"]
    assert sum(ln.startswith("| filter | quantity | unit | rms |") for ln in table_rows) == 1
    kf = [ln for ln in table_rows if ln.startswith("| kf | mu_x |")]
    ukf = [ln for ln in table_rows if ln.startswith("| ukf | mu_x |")]
    assert len(kf) == 1 and len(ukf) == 1
    assert "| ekf |" not in text  # the incomplete run is not reported
    # kf final mu errors 1..5 arcmin (6th diverged); ukf twice as large
    assert f"| kf | mu_x | arcmin | {math.sqrt(11):.4g} |" in kf[0]
    assert f"| ukf | mu_x | arcmin | {2 * math.sqrt(11):.4g} |" in ukf[0]
    for group in GROUPS:
        png = out / f"envelope_{group}.png"
        assert png.read_bytes()[:4] == b"\x89PNG"
        assert f"](envelope_{group}.png)" in text
    assert (out / "nees.png").exists() and "](nees.png)" in text
    # provenance summary: one row per run with wall time, n, backend, git rev
    assert "| filter | run | n_realisations | wall_time_s | backend |" in text
    assert "| kf | 2024-05-01/12-00-00/0 | 6 | 3.5 |" in text
    assert "| ukf | 2024-05-01/12-00-00/1 | 6 | 4.5 |" in text
    assert R.git_revision()[:7] in text or "unknown" in text
    assert [p.name for p in out.iterdir() if p.name.endswith(".tmp")] == []


def test_main_cli(multirun, tmp_path, capsys):
    out = tmp_path / "cli"
    rc = report.main([str(multirun), "--out", str(out), "--by", "filter,matching"])
    assert rc == 0
    said = capsys.readouterr()
    assert said.out.strip() == str(out / "report.md")
    assert said.err.startswith("tacmc.report: left out 1 folder(s), incomplete")
    text = (out / "report.md").read_text()
    assert "| filter | matching | quantity |" in text
    assert report.main([str(tmp_path / "missing")]) == 1
    assert "error:" in capsys.readouterr().err


def test_single_run_default_out_and_no_varying_column(tmp_path):
    run = tmp_path / "run"
    _make_run(run, {"filter": "kf"}, nees=False)
    assert report.main([str(run)]) == 0
    text = (run / "report" / "report.md").read_text()
    assert "one cell" in text
    assert "| quantity | unit | rms |" in text
    assert not (run / "report" / "nees.png").exists()
    assert R.is_complete(run)  # the report directory does not disturb the run


def test_cell_summary_one_row_per_cell(multirun):
    with pytest.warns(UserWarning, match="incomplete"):
        real, ts = report.load(multirun)
    walls = {d: 3.5 + i for i, d in enumerate(sorted(real["run_dir"].unique()))}
    s = report.cell_summary(real, ts, ["filter"], wall_time_s=walls)
    assert s["filter"].tolist() == ["kf", "ukf"] and "run" not in s.columns
    kf = s.set_index("filter").loc["kf"]
    last = ts[(ts["filter"] == "kf") & (ts["quantity"] == "mu_y")].sort_values("t_s").iloc[-1]
    assert kf["mu_y_rms"] == pytest.approx(last["rms"] / ARCMIN)
    assert kf["mu_y_sigma"] == pytest.approx(0.5)
    assert "phi_x_rms" not in s.columns  # not estimated in these runs: no column
    assert (kf["diverged"], kf["n"], kf["wall_time_s"]) == (1, 6, 3.5)
    assert kf["verdict"] in report.VERDICTS and kf["reason"].startswith("RMS/σ")
    assert kf["ratio_max"] == pytest.approx(max(kf[f"mu_{a}_rms"] / 0.5 for a in "xyz"))
    # a cell spread over two runs gives one row per run, never a mix
    run0 = multirun / "2024-05-01" / "12-00-00" / "0"
    again = multirun.parent / "again"
    _make_run(again, {"scenario": "paper", "matching": "vel_att",
                      "lever_arm_compensation": True, "filter": "kf"}, seed=5)
    real2, ts2 = report.load([run0, again])
    s2 = report.cell_summary(real2, ts2, ["filter"])
    assert sorted(s2["run"]) == ["0", "again"] and s2["wall_time_s"].isna().all()


def test_plot_cells_small_multiples(tmp_path):
    _, ts = _make_run(tmp_path / "r", {"filter": "kf"})
    ts = pd.concat([ts, ts.assign(filter="ukf")])
    paths = report.plot_cells(ts, tmp_path / "p", ["filter"])
    # μ first (the verdict's groups lead), then the other groups, then the NEES panels
    assert [p.name for p in paths] == ["cells_mu.png", "cells_dv.png", "cells_theta_dot.png",
                                       "cells_nees.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
    assert [p.name for p in report.plot_cells(ts, tmp_path / "p", ["filter"], groups="mu")] == [
        "cells_mu.png", "cells_nees.png"]
    with pytest.raises(ValueError, match="groups"):
        report.plot_cells(ts, tmp_path / "p", ["filter"], groups=["phi"])


class _Page(HTMLParser):
    """The parts of report.html the tests look at: images, the comparison table's rows."""

    def __init__(self):
        super().__init__()
        self.imgs, self.rows, self.scripts, self.links = [], [], 0, []
        self._in_cmp = self._row = None
        self._text = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a)
        elif tag == "script":
            self.scripts += 1
        elif tag in ("link", "iframe", "object", "embed"):
            self.links.append(tag)
        elif tag == "table" and a.get("id") == "comparison":
            self._in_cmp = True
        elif tag == "tr" and self._in_cmp and "cell" in (a.get("class") or "").split():
            self._row = []
        elif tag == "td" and self._row is not None:
            self._text = []

    def handle_endtag(self, tag):
        if tag == "table":
            self._in_cmp = None
        elif tag == "td" and self._row is not None:
            self._row.append(" ".join("".join(self._text).split()))
        elif tag == "tr" and self._row is not None:
            self.rows.append(self._row)
            self._row = None

    def handle_data(self, data):
        self._text.append(data)


def test_report_html_is_self_contained(multirun, tmp_path):
    out = tmp_path / "rep"
    with pytest.warns(UserWarning, match="incomplete"):
        report.write_report(multirun, out)
    page = (out / report.HTML_FILE).read_text(encoding="utf-8")
    assert page.startswith("<!doctype html>") and "<style>" in page
    p = _Page()
    p.feed(page)
    assert p.scripts == 0 and p.links == []  # no script, nothing fetched
    assert "http://" not in page and "https://" not in page
    pngs = sorted(out.glob("*.png"))
    assert len(p.imgs) == len(pngs) > 0
    for img in p.imgs:
        head, _, data = img["src"].partition(",")
        assert head == "data:image/png;base64"
        assert base64.b64decode(data)[:8] == b"\x89PNG\r\n\x1a\n"
        assert img.get("alt")
    # one row per cell: its key, the 3 μ axes (no θ, φ here), verdict, diverged, settling,
    # wall time
    assert [r[0] for r in p.rows] == ["kf", "ukf"]
    kf = p.rows[0]
    assert len(kf) == 1 + 3 + 4
    assert all(c.endswith("σ 0.500") for c in kf[1:4])
    assert kf[4].startswith("overconfidentRMS/σ")  # RMS ≈ 1′ over σ = 0.5′
    assert kf[5] == "1 / 6" and kf[7] == "3.50"
    assert report.VERDICT_RULE.split(":")[0] in page and "[0.8, 1.25]" in page
    # the page comes before the long tables: comparison, plots, then every quantity
    assert page.index('id="comparison"') < page.index("<img") < page.index("every quantity")


# ---- the page in a real browser -------------------------------------------------------

ARTIFACTS = Path(os.environ.get("TACMC_TEST_ARTIFACTS",
                                Path(__file__).resolve().parents[2] / "test-artifacts"))
SHOT_WIDTH = 1400  # px
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
# added to a copy of the page only: the page itself has no script
PROBE = """<script>
window.addEventListener("load", function () {
  var imgs = Array.prototype.map.call(document.images, function (i) {
    return {w: i.naturalWidth, h: i.naturalHeight, complete: i.complete};
  });
  var pre = document.createElement("pre");
  pre.id = "probe";
  pre.textContent = JSON.stringify({images: imgs,
                                    height: document.documentElement.scrollHeight});
  document.body.appendChild(pre);
});
</script>
"""


def _chromium(*args, profile):
    exe = next((shutil.which(b) for b in BROWSERS if shutil.which(b)), None)
    if exe is None:
        pytest.skip("report.html not checked in a browser: no Chromium on PATH (looked for "
                    + ", ".join(BROWSERS) + "); `make browser` installs Debian's chromium "
                    "package with apt-get, and .ci/run runs it before the tests")
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
           "--no-first-run", f"--user-data-dir={profile}", *args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-2000:]
    return p.stdout


def test_report_html_in_headless_chromium(multirun, tmp_path, capsys):
    """Chromium opens report.html from file://: every image decoded (naturalWidth > 0), the
    comparison table rendered with one row per cell; a full-page screenshot is kept."""
    out = tmp_path / "rep"
    with pytest.warns(UserWarning, match="incomplete"):
        report.write_report(multirun, out)
    page = out / report.HTML_FILE
    probe = out / "probe.html"
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"),
                     encoding="utf-8")
    # the probe measures the page at the screenshot's width, so the height fits it
    dom = _chromium(f"--window-size={SHOT_WIDTH},900", "--virtual-time-budget=10000",
                    "--dump-dom", probe.as_uri(), profile=tmp_path / "profile")
    p = _Page()
    p.feed(dom)
    m = re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)
    assert m, "the page's load event never fired: " + dom[-500:]
    got = json.loads(html.unescape(m.group(1)))
    assert len(got["images"]) == len(list(out.glob("*.png"))) > 0
    assert all(i["complete"] and i["w"] > 0 and i["h"] > 0 for i in got["images"]), got
    assert [r[0] for r in p.rows] == ["kf", "ukf"]  # one rendered row per cell

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTIFACTS / "report.png"
    shot.unlink(missing_ok=True)
    height = min(max(int(got["height"]), 600), 16000)
    _chromium(f"--window-size={SHOT_WIDTH},{height}", f"--screenshot={shot}", page.as_uri(),
              profile=tmp_path / "profile")
    with capsys.disabled():
        print(f"\nscreenshot of report.html: {shot}")
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", shot.read_bytes()[16:24])
    assert (w, h) == (SHOT_WIDTH, height)


def test_a_report_writes_only_into_a_report_folder_and_one_at_a_time(tmp_path):
    """--out naming a user's folder (a file that is not a report's) is refused and left as
    it was; a second report while one holds the folder's lock is refused, touching
    nothing; a report again into a report's folder replaces it, leaving none of the earlier
    report's figures beside the new one's."""
    from tacmc.results.lock import cell_lock

    run = tmp_path / "run"
    _make_run(run, {"filter": "kf"}, nees=False)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    (mine / "report.md").write_text("my own report")
    with pytest.raises(ValueError, match=r"^--out .*mine: a folder that is not a tacmc "
                                         r"report's \(it holds notes.txt\)"):
        report.write_report(run, mine)
    assert (mine / "report.md").read_text() == "my own report"
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt", "report.md"]
    out = tmp_path / "rep"
    report.write_report(run, out)
    assert (out / report.REPORT_MARKER).is_file()
    (out / "envelope_stale.png").write_bytes(b"\x89PNG old")
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with cell_lock(out):
        with pytest.raises(ValueError, match=r"another report is being written there"):
            report.write_report(run, out)
        assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()
                and not p.name.startswith(".tacmc.lock")} == \
            {k: v for k, v in before.items() if not k.startswith(".tacmc.lock")}
    report.write_report(run, out)
    assert not (out / "envelope_stale.png").exists()


def test_the_report_names_every_folder_it_left_out(multirun, tmp_path, capsys):
    """A half-written cell (its manifest not matching its files) and one stopped before its
    manifest are named with the reason on the report's page and on stderr, and the count
    says how many runs the report is from."""
    root = multirun / "2024-05-01" / "12-00-00"
    _make_run(root / "3", {"scenario": "paper", "matching": "vel_att",
                           "lever_arm_compensation": True, "filter": "fmkf"}, seed=3)
    (root / "3" / R.MANIFEST_FILE).unlink()
    assert report.main([str(multirun), "--out", str(tmp_path / "rep")]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("tacmc.report: left out "), err
    line = err[0]
    assert "manifest does not match its files" in line and line.count("12-00-00/2") == 1
    assert "no manifest.json" in line and "12-00-00/3" in line
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "from 2 run(s)" in md and "Left out: " in md and "no manifest.json" in md


def test_ctrl_c_during_a_report_or_a_gather_is_one_line(multirun, tmp_path, capsys,
                                                         monkeypatch):
    """Ctrl-C while the report writes (or while gather builds the dataset): exit 130, one
    line saying what state the output is in, no traceback; gather replaced nothing."""
    import tacmc.report.analysis as A
    from tacmc.results import dataset

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(A, "_write_report", interrupted)
    assert report.main([str(multirun), "--out", str(tmp_path / "rep")]) == 130
    err = [ln for ln in capsys.readouterr().err.splitlines() if "interrupted" in ln]
    assert len(err) == 1 and "run the same command again" in err[0]
    monkeypatch.setattr(dataset, "_select", interrupted)
    assert dataset.main([str(multirun)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tacmc.gather: interrupted"), err
    assert not (multirun / "dataset").exists()
