"""The Sec. 4 reproduction command writes its table and figures."""

import csv

from baselines import reproduce


def test_reproduce_writes_tables_and_figures(tmp_path, capsys):
    """A 3-trial run writes table.md/csv (6 configurations x 3 trials), Fig. 4-6 PNGs and a long run."""
    reproduce.main(["--out", str(tmp_path), "--trials", "3", "--long", "3", "--quiet"])
    for law in ("smooth", "constant"):
        for fig in ("fig4", "fig5", "fig6"):
            assert (tmp_path / f"{fig}_{law}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader(open(tmp_path / "table.csv")))
    assert len(rows) == 2 * 3 * 3
    assert {r["method"] for r in rows} == {"rlc", "fb_dob", "fb_only"}
    long_rows = list(csv.DictReader(open(tmp_path / "long.csv")))
    assert {r["method"] for r in long_rows} == {"rlc", "rlc_filtered", "rlc_filtered_continuous"}
    assert len(long_rows) == 2 * 3 * 3
    table = (tmp_path / "table.md").read_text()
    assert table.count("\n| smooth |") == 3 and "RMS@2" in table
    assert "wrote" in capsys.readouterr().out
