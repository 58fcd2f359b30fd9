"""The paper study's report (bench/paper_study_report.py): the size ablation takes each
policy's Table 2 cell from the main study, and the README block is rewritten in place."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from ngf_rt.train import study

_spec = importlib.util.spec_from_file_location(
    "paper_study_report", Path(__file__).parents[1] / "bench" / "paper_study_report.py"
)
assert _spec is not None and _spec.loader is not None
report = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(report)


def _rows(path: Path, cells: list[tuple[str, int, str, float]]) -> None:
    for seed, (policy, demos, size, delta) in enumerate(cells):
        row = study.StudyRow(policy, demos, seed, 2000, 1e-3, delta, 0.01, 0.0, 1.0, "", "")
        row.net_size = size
        study._append_row(path, row)


def test_the_size_ablation_takes_table2_cells_from_the_main_study(tmp_path: Path) -> None:
    main, ablation = tmp_path / "main.csv", tmp_path / "sizes.csv"
    # the main study: Table 2 networks (ngf / rmp "median", nn "large"), N = 30 and another N
    _rows(main, [("ngf", 30, "table2", 0.150), ("ngf", 30, "table2", 0.152)])
    _rows(main, [("nn", 30, "table2", 0.170), ("ngf", 10, "table2", 0.3)])
    _rows(ablation, [("ngf", 30, "small", 0.160), ("ngf", 30, "large", 0.140)])
    _rows(ablation, [("nn", 30, "small", 0.180)])
    rep = report.sizes_report(main, ablation)
    cells = rep["cells"]
    assert cells[("ngf", "median")]["seeds"] == 2  # the main study's N = 30, not N = 10
    assert cells[("ngf", "median")]["test_delta_mean"] == pytest.approx(0.151)
    assert cells[("ngf", "small")]["test_delta_mean"] == pytest.approx(0.160)
    assert cells[("ngf", "large")]["test_delta_mean"] == pytest.approx(0.140)
    assert cells[("nn", "large")]["test_delta_mean"] == pytest.approx(0.170)  # nn's Table 2
    assert cells[("nn", "median")]["seeds"] == 0 and cells[("rmp", "median")]["seeds"] == 0
    ngf_line = next(line for line in rep["table"] if line.startswith("| ngf "))
    assert "(64, 32) / (128, 64) / (256, 128)" in ngf_line
    assert ngf_line.endswith("| 160.0 +- 0.0 (n=1) | 151.0 +- 1.4 (n=2) | 140.0 +- 0.0 (n=1) |")


def test_the_readme_block_is_rewritten_between_its_markers_only(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"before\n{report.README_BEGIN}\nold table\n{report.README_END}\nafter\n")
    report.rewrite_readme(readme, [report.README_BEGIN, "new table", report.README_END])
    assert readme.read_text() == (
        f"before\n{report.README_BEGIN}\nnew table\n{report.README_END}\nafter\n"
    )
    readme.write_text("no block here\n")
    with pytest.raises(SystemExit, match="no .* block to rewrite"):
        report.rewrite_readme(readme, ["x"])
    assert readme.read_text() == "no block here\n"  # nothing lost
