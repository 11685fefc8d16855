"""CSV rows checked against the sidecar's exact spline (issue 14).

``slung verify`` flies the sidecar's spline; a CSV edited after planning must not verify:
every row is compared with the spline at its own time (1e-9 of each field's scale,
``slung.io.row_check``). ``slung plot`` warns and still plots. A sidecar without a spline
(collocation) is skipped.
"""

from __future__ import annotations

import json
import shutil

import pytest

from slung.cli import main
from slung.io.row_check import REL_TOL, RowMismatchError, check_rows
from slung.io.trajectory_files import read_trajectory_files


@pytest.fixture(scope="module")
def plan_csv(tmp_path_factory):
    """The fixed_time example: rotor model, so the CSV has rotor_1..4 columns."""
    d = tmp_path_factory.mktemp("rows")
    out = d / "ft.csv"
    assert main(["plan", "--example", "fixed_time", "-o", str(out), "--quiet"]) == 0
    return out


def _copy(src, dst_dir, name="e"):
    dst = dst_dir / f"{name}.csv"
    shutil.copyfile(src, dst)
    shutil.copyfile(src.with_suffix(".json"), dst.with_suffix(".json"))
    return dst


def _edit(path, row, column, change):
    """Apply ``change`` (float -> str) to one cell (``row`` numbered as in the file)."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    j = header.index(column)
    cells = lines[row - 1].split(",")
    cells[j] = change(float(cells[j]))
    lines[row - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    return j + 1


def test_clean_file_passes(plan_csv):
    tf = read_trajectory_files(plan_csv, check_rows=True)
    assert tf.rows_checked is True
    assert "rotor_1" in tf.samples
    assert read_trajectory_files(plan_csv).rows_checked is None    # not asked


def test_ten_significant_digits_pass(plan_csv, tmp_path):
    """The spec's minimum precision (10 significant digits, <= 5e-10 relative) passes."""
    path = _copy(plan_csv, tmp_path)
    lines = path.read_text().splitlines()
    rows = [",".join(f"{float(c):.10g}" for c in ln.split(",")) for ln in lines[1:]]
    path.write_text("\n".join([lines[0]] + rows) + "\n")
    assert read_trajectory_files(path, check_rows=True).rows_checked is True


def test_edited_cell_fails_verify_with_row_and_column(plan_csv, tmp_path, capsys):
    path = _copy(plan_csv, tmp_path)
    col = _edit(path, 12, "vL_y", lambda v: repr(v + 1.0))
    assert main(["verify", str(path)]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("slung: error: ")
    assert f"row 12 column 'vL_y' (column {col})" in err[0]
    assert "difference 1 > tolerance" in err[0]
    with pytest.raises(RowMismatchError, match="row 12 column 'vL_y'"):
        read_trajectory_files(path, check_rows=True)
    # the engine comparison checks the rows too (before importing anything heavy)
    with pytest.raises(RowMismatchError):
        from slung.verify import compare_file
        compare_file(str(path))


@pytest.mark.parametrize("column,rel", [("rotor_3", 1e-6), ("R_12", 1e-7), ("psi", 1e-6),
                                        ("M_z", 1e-6), ("dOmega_x", 1e-6)])
def test_small_edits_are_caught(plan_csv, tmp_path, column, rel):
    """Edits far below what the other consistency checks see (rotor, extension columns)."""
    path = _copy(plan_csv, tmp_path)
    tf = read_trajectory_files(plan_csv)
    scale = max(abs(float(v)) for v in tf.samples[column.split("_")[0] if column != "rotor_3"
                                                  else column].ravel()) or 1.0
    _edit(path, 300, column, lambda v: repr(v + rel * scale))
    assert rel > 10 * REL_TOL
    with pytest.raises(RowMismatchError, match=f"row 300 column '{column}'"):
        read_trajectory_files(path, check_rows=True)


def test_plot_warns_and_still_plots(plan_csv, tmp_path, capsys):
    path = _copy(plan_csv, tmp_path)
    _edit(path, 40, "f", lambda v: repr(v * 1.01))
    png = tmp_path / "e.png"
    assert main(["plot", str(path), "-o", str(png)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("slung: warning: ") and "row 40 column 'f'" in err[0]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sidecar_without_spline_is_skipped(plan_csv, tmp_path):
    path = _copy(plan_csv, tmp_path)
    side = json.loads(path.with_suffix(".json").read_text())
    del side["trajectory"]
    path.with_suffix(".json").write_text(json.dumps(side))
    _edit(path, 12, "vL_y", lambda v: repr(v + 1.0))
    tf = read_trajectory_files(path, check_rows=True)
    assert tf.rows_checked is False
    assert check_rows(tf) is False
