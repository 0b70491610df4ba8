"""The README's benchmark table (benchmarks.readme) from real --quick benchmark outputs,
and benchmarks.start; never timing values."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from benchmarks import readme, start


def test_the_section_between_the_markers_is_replaced_and_the_rest_kept() -> None:
    text = f"intro\n{readme.BEGIN}\nold table\n{readme.END}\nafter\n"
    assert (
        readme.replace_section(text, "new") == f"intro\n{readme.BEGIN}\nnew\n{readme.END}\nafter\n"
    )
    for bad in (
        "no markers",
        f"{readme.END}\n{readme.BEGIN}",
        f"{readme.BEGIN}{readme.BEGIN}{readme.END}",
    ):
        with pytest.raises(ValueError, match="needs one"):
            readme.replace_section(bad, "new")


def test_a_missing_input_is_refused_and_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "README.md"
    target.write_text(f"{readme.BEGIN}\nkept\n{readme.END}\n")
    assert readme.main(["--dir", str(tmp_path), "--readme", str(target)]) == 2
    assert "controllers.json is missing" in capsys.readouterr().err
    assert "kept" in target.read_text()


def test_start_refuses_no_repeats() -> None:
    with pytest.raises(ValueError, match="repeats must be >= 1"):
        start.run(0)


@pytest.mark.slow
def test_the_table_from_one_quick_run_of_each_benchmark(tmp_path: Path) -> None:
    """controllers and batch --quick, start with 1 repeat: every target has its row."""
    pytest.importorskip("cvxopt")
    from benchmarks import batch, controllers

    with contextlib.redirect_stdout(io.StringIO()):
        assert controllers.main(["--quick", "--json", str(tmp_path / "controllers.json")]) == 0
        assert batch.main(["--quick", "--json", str(tmp_path / "batch.json")]) == 0
        assert start.main(["--repeats", "1", "--json", str(tmp_path / "start.json")]) == 0
    target = tmp_path / "README.md"
    target.write_text(f"# x\n{readme.BEGIN}\n{readme.END}\ntail\n")
    assert readme.main(["--dir", str(tmp_path), "--readme", str(target)]) == 0
    text = target.read_text()
    assert text.startswith("# x\n") and text.endswith("tail\n")
    body = text.split(readme.BEGIN)[1].split(readme.END)[0]
    rows = [line for line in body.splitlines() if line.startswith("| ") and "---" not in line]
    b = json.loads((tmp_path / "batch.json").read_text())
    # the header, one row per target, and the batch with the compiled decision (numba)
    assert len(rows) == 1 + 10 + ("target_compiled_decide" in b)
    assert all(("met" in row) for row in rows[1:])
    s = json.loads((tmp_path / "start.json").read_text())
    assert s["prove_default"]["cpu_s"] > 0 and s["prove_relative"]["slowest_obligation"]["number"]
