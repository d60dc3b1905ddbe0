"""The paper's figures and report, as pure functions of sweep rows (the shipped CSVs)."""

from pathlib import Path

from robotherd.study import figure_png, report_markdown
from robotherd.sweep import _JOB_FIELDS, read_csv

PAPER = Path(__file__).resolve().parent.parent / "renders" / "paper"


def test_report_of_the_shipped_rows_is_the_shipped_report():
    data = {name: read_csv(PAPER / f"{name}.csv") for name in ("fig4", "fig5", "fig6")}
    text = report_markdown(data)
    assert text == (PAPER / "report.md").read_text()
    for title in ("Fig. 4", "Fig. 5", "Fig. 6"):
        assert f"## {title}" in text
    assert report_markdown({"fig5": data["fig5"]}).count("## Fig.") == 1


def test_figures_are_pngs_and_deterministic():
    rows = read_csv(PAPER / "fig4.csv")
    first = figure_png(rows, "fig4", _JOB_FIELDS)
    assert first[:8] == b"\x89PNG\r\n\x1a\n" and first == figure_png(rows, "fig4", _JOB_FIELDS)
    assert first == (PAPER / "fig4.png").read_bytes()
