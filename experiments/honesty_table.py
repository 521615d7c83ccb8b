"""Is the filter honest? The verdict of every filter × matching cell of the paper's case.

    python experiments/honesty_table.py [--n 256] [--model honest|rigid|...]
        [--installation paper|fleet] [--filters kf,fmkf,ukf,ssukf] [--resume]
        [--out experiments_out/honesty] [--doc docs/results/honesty.md] [--skip-run]
        [--schemes vel_sf,rate_sf]

Runs the paper's §7 case (moored, 600 s, physical tuning, the filter model ``--model``:
default ``honest``, the command line's default; ``rigid`` is the paper's 15 states; the
installation ``--installation``: default ``paper``, its one μ, or ``fleet``) through the
CLI for kf, fmkf, ukf, ssukf × vel, vel_rate, vel_att, vel_rate_att, vel_sf, rate_sf, and
nnkf × vel_rate and vel_att (the schemes with shipped weights), then writes
``docs/results/honesty.md``: per cell the verdict of :func:`tacmc.report.honesty_verdict`
(the rule printed under the table), the final RMS/σ range of each of the μ, θ, φ groups,
the share of stored times from 20 s on at which the mean NEES lies inside / above its
χ² 95 % band, and the final mean NEES over its degrees of freedom.

``--schemes S,…``: run only those schemes' cells (into ``--out``/cells-S…) and replace their
rows in the existing ``--doc``, keeping the others, with a note under the table naming the
command; for a change that touches only those cells (the others' results are then the same
bits). A sweep directory that already holds complete cells is refused (the sweep would keep
them, whatever code made them) unless ``--resume`` says to finish that run.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from tacmc import report
from tacmc.report import honesty

SCHEMES = "vel,vel_rate,vel_att,vel_rate_att,vel_sf,rate_sf"
MODELS = {"rigid": ": the paper's 15 states, rigid lever arm, nominal rate row",
          "honest": (", chosen per cell: the slave's biases as states, and the master's "
                     "specific-force error where the scheme has a specific-force row, the "
                     "integrated model where it has a velocity or a specific-force row, "
                     "the increment rate row with the master's gyro bias where it has velocity "
                     "and rate rows and the filter carries the cross-covariance (kf, fmkf, "
                     "ukf, ssukf; beside it no attitude row, which reads the same two INS "
                     "attitudes), the master INS's attitude error and gyro bias where it "
                     "has an attitude row and no increment row; 21–27 states")}


def sweep(out: Path, n: int, extra: list, resume: bool = False) -> None:
    """``python -m tacmc -m`` into ``out``. Its resume keeps complete cells, whose identity is
    their configuration, not the code: cells of an earlier run are refused unless ``resume``
    (after a code change they would be stale)."""
    done = sorted(out.glob("*/manifest.json")) if out.exists() else []
    if done and not resume:
        raise SystemExit(f"honesty_table: {out} holds {len(done)} complete cell(s) of an earlier "
                         "run, which the sweep would keep as they are: remove it to recompute "
                         "them, or pass --resume to finish that run")
    cmd = [sys.executable, "-m", "tacmc", "-m", f"mc.n_realisations={n}",
           f"hydra.sweep.dir={out}", *extra]
    print(" ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def _range(ratios: dict, group: str) -> str:
    v = [r for q, r in ratios.items() if q.rsplit("_", 1)[0] == group]
    return f"{min(v):.2f}–{max(v):.2f}" if v else "–"


def table(paths) -> str:
    """The Markdown table of every cell found under ``paths``."""
    _, ts = report.load(paths)
    rows = ["| filter | matching | verdict | μ RMS/σ | θ RMS/σ | φ RMS/σ | NEES inside | "
            "above | final NEES/dof |", "|---|---|---|---|---|---|---:|---:|---:|"]
    cells = []
    for (f, m), g in ts.groupby(["filter", "matching"], sort=False):
        v = honesty.honesty_verdict(g)
        cells.append((f, m, v, honesty.final_nees_per_dof(g)))
    cells.sort(key=lambda c: _row_order(c[:2]))
    for f, m, v, nd in cells:
        rows.append(f"| {f} | {m} | {v.verdict} | {_range(v.ratios, 'mu')} | "
                    f"{_range(v.ratios, 'theta')} | {_range(v.ratios, 'phi')} | "
                    f"{100 * v.nees_inside:.0f} % | {100 * v.nees_above:.0f} % | {nd:.2f} |")
    return "\n".join(rows)


def _row_order(cell):
    """Sort key of a (filter, matching) cell: the family's order, then the schemes'."""
    order = {k: i for i, k in enumerate(("kf", "fmkf", "ukf", "ssukf", "nnkf"))}
    schemes = SCHEMES.split(",")
    return (order.get(cell[0], 9), schemes.index(cell[1]) if cell[1] in schemes else 9)


def merge_rows(old_table: str, new_table: str) -> str:
    """``old_table`` with the rows of ``new_table`` (keyed by filter and matching) in place of
    its own; a row it lacks (a cell new to the table) is added in the table's order."""
    def key(line):
        return tuple(c.strip() for c in line.strip().strip("|").split("|")[:2])

    new = {key(line): line for line in new_table.splitlines()[2:]}
    old = old_table.splitlines()
    rows = {key(line): new.get(key(line), line) for line in old[2:]} | new
    return "\n".join(old[:2] + [rows[k] for k in sorted(rows, key=_row_order)])


FILTERS = "kf,fmkf,ukf,ssukf"


def options(installation: str = "paper", filters: str = FILTERS) -> str:
    """The command-line options (leading space each) that differ from the defaults."""
    return ((f" --installation {installation}" if installation != "paper" else "")
            + (f" --filters {filters}" if filters != FILTERS else ""))


def document(n: int, model: str, table_md: str, note: str = "",
             installation: str = "paper", filters: str = FILTERS) -> str:
    fleet = installation != "paper"
    opt = options(installation, filters)
    return "\n".join([
        "# Is the filter honest? Every filter × matching cell of the paper's case"
        + (f" over a fleet of installations (`installation={installation}`)" if fleet else ""),
        "",
        f"{n} realisations per cell, the paper's §7 case (moored, 600 s, physical "
        f"tuning, filter model `model={model}`{MODELS.get(model, '')}"
        + (f"; the mounting misalignment μ drawn per realisation, `installation={installation}`"
           if fleet else "") + "). "
        "RMS/σ: final ensemble RMS error over the RMS of the filter's own σ, the range over "
        "the group's three axes. NEES inside / above: share of the stored times from 20 s "
        "on at which the mean NEES lies inside / above its χ² 95 % band. Made by "
        f"`python experiments/honesty_table.py --n {n} --model {model}{opt}`."
        + (" The default model, `model=honest`: [honesty_default.md](honesty_default.md)."
           if model == "rigid" else ""), "",
        table_md, "", *([note, ""] if note else []), "Rule: " + honesty.VERDICT_RULE, ""])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--out", default="experiments_out/honesty")
    ap.add_argument("--doc", default="docs/results/honesty.md")
    ap.add_argument("--model", default="honest", help="the model group (conf/model)")
    ap.add_argument("--installation", default="paper",
                    help="the installation group (conf/installation): paper, the paper's one "
                         "μ (its case, and these tables), or fleet, μ drawn per realisation")
    ap.add_argument("--skip-run", action="store_true", help="only rebuild the table")
    ap.add_argument("--schemes", help="re-run only these schemes and replace their rows")
    ap.add_argument("--filters", default=FILTERS,
                    help="the filters' cells to run (nnkf × vel_rate, vel_att is added with "
                    "--model rigid)")
    ap.add_argument("--resume", action="store_true",
                    help="finish an interrupted run in --out (keeps its complete cells)")
    a = ap.parse_args(argv)
    out, doc = Path(a.out), Path(a.doc)
    if a.schemes:
        cells = out / ("cells-" + a.schemes.replace(",", "-"))
        if not a.skip_run:
            sweep(cells, a.n, [f"installation={a.installation}", f"filter={a.filters}",
                               f"matching={a.schemes}", f"model={a.model}"], a.resume)
        lines = doc.read_text().splitlines()
        old = "\n".join(line for line in lines if line.startswith("|"))
        cmd = (f"python experiments/honesty_table.py --n {a.n} --model {a.model}"
               f"{options(a.installation, a.filters)} --schemes {a.schemes}")
        # the prose between the table and the rule, less an earlier note of this command
        end = max(i for i, line in enumerate(lines) if line.startswith("|"))
        rule = next(i for i, line in enumerate(lines) if line.startswith("Rule: "))
        prose = "\n".join(line for line in lines[end + 1:rule]
                          if f"re-run by `{cmd}`" not in line).strip()
        which = (f"{', '.join(a.filters.split(','))} × " if a.filters != FILTERS else "")
        note = (f"The {which}{', '.join(a.schemes.split(','))} rows were re-run by `{cmd}` "
                "after a change to their rows only; the other cells' results are the same "
                "bits.")
        # the header names the command of the whole table (every filter), the note this
        # re-run
        doc.write_text(document(a.n, a.model, merge_rows(old, table([cells])),
                                "\n\n".join(p for p in (prose, note) if p), a.installation))
        print(doc)
        return 0
    if not a.skip_run:
        inst = f"installation={a.installation}"
        sweep(out / "family", a.n, [inst, f"filter={a.filters}", f"matching={SCHEMES}",
                                    f"model={a.model}"], a.resume)
        if a.model == "rigid" and "nnkf" not in a.filters:  # the only model with weights
            # the shipped weights were trained on the paper's installation: elsewhere they
            # run only when asked to (what this table measures is how they fare there)
            other = ["filter.options.allow_other_setup=true"] \
                if a.installation != "paper" else []
            sweep(out / "nnkf", a.n, [inst, "filter=nnkf", "matching=vel_rate,vel_att",
                                      "model=rigid", *other], a.resume)
    doc.write_text(document(a.n, a.model, table([out]), installation=a.installation,
                            filters=a.filters))
    print(doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
