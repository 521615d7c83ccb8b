"""The paper's Table 1 beside a cell that is the paper's case, and nowhere else."""

from __future__ import annotations

import math

import pandas as pd

from tacmc.report import html, paper

PAPER_CELL = {"scenario": "moored", "matching": "vel_rate", "filter": "kf",
              "lever_arm_compensation": True, "model": "rigid"}


def test_table1_only_for_the_papers_case():
    assert paper.table1(PAPER_CELL)["mu_y"] == 3.8
    assert paper.table1({**PAPER_CELL, "lever_arm_compensation": False})["theta_x"] == 42.6
    assert paper.table1({**PAPER_CELL, "filter": "ukf"}) is None
    assert paper.table1({**PAPER_CELL, "matching": "vel_att"}) is None
    assert paper.table1({**PAPER_CELL, "chain__errors__lever_arm_m": "[5,5,5]"}) is None
    assert paper.table1({**PAPER_CELL, "chain__errors__delay_s": math.nan}) is not None
    assert paper.table1({**PAPER_CELL, "chain__duration_s": 600.0}) is not None
    assert paper.table1({**PAPER_CELL, "chain__duration_s": 120.0}) is None


def test_the_comparison_table_shows_it():
    row = {"filter": "kf", "mu_x_rms": 2.1, "mu_x_sigma": 2.0, "mu_x_paper": 2.4,
           "verdict": "honest", "reason": "", "diverged": 0, "n": 8, "settling_s": 100.0,
           "settling_quantity": "mu_x", "wall_time_s": 1.0}
    other = {**row, "filter": "ukf", "mu_x_paper": math.nan}
    page = html.comparison(pd.DataFrame([row, other]), ["filter"], ["mu_x"], "arcmin")
    assert page.count("paper 2.40") == 1
