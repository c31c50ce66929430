"""Bad output paths, a full disk and out-of-range numbers: one line naming the thing, documented exit codes.

Exit codes (``aquajepa.cli_errors``): 2 invalid input (an option value, an output path that is a
file or cannot be written), 1 the work failed (a full disk among others), never a traceback.
"""

from __future__ import annotations

import errno
import os
import pathlib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from aquajepa import cli_errors
from aquajepa.cli import app


def _invoke(args: list[str]):
    return CliRunner().invoke(app, [str(a) for a in args])


def _one_error_line(result, code: int) -> str:
    """The single ``error: ...`` line of a command that exited with ``code`` (and no traceback)."""
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


def _commands(out: Path, inputs: Path) -> dict[str, list]:
    """Every command that writes, with ``out`` as its output folder (or the folder of its output file)."""
    return {
        "collect": ["collect", "--out", out, "--episodes", 3, "--duration", 1, "--no-progress"],
        "train": ["train", "--method", "aquajepa_base", "--data", inputs, "--out", out, "--no-progress"],
        "evaluate-prediction": ["evaluate-prediction", "--checkpoint", inputs, "--data", inputs, "--out", out],
        "benchmark": ["benchmark", "--models", inputs, "--study", "ensemble", "--out", out, "--no-progress"],
        "benchmark-plot": ["benchmark-plot", "--results", inputs, "--scenario", "open_arc/j0.10/nominal/r0",
                           "--out", out / "plot.png"],
        "benchmark-video": ["benchmark-video", "--study", "ensemble", "--method", "reactive",
                            "--scenario", "open_arc/j0.10/nominal/r0", "--out", out / "episode.gif"],
        "sim demo": ["sim", "demo", "--out", out],
        "data import-bag": ["data", "import-bag", inputs, "--out", out],
        "export": ["export", "--models", inputs, "--out", out],
        "reproduce": ["reproduce", "--preset", "smoke", "--out", out, "--quiet"],
    }


COMMANDS = list(_commands(Path("o"), Path("i")))


@pytest.mark.parametrize("command", COMMANDS)
def test_out_a_regular_file_is_refused_in_one_line(command, tmp_path) -> None:
    out = tmp_path / "taken"
    out.write_text("mine\n")
    args = _commands(out, tmp_path)[command]
    line = _one_error_line(_invoke(args), 2)
    if "--out" in args and args[args.index("--out") + 1] == out:
        assert line == f"error: --out {out}: is a file, not a folder"
    else:  # the output is a file inside it
        assert line.startswith(f"error: --out {out}/") and line.endswith(f": {out} is a file, not a folder")
    assert out.read_text() == "mine\n"


@pytest.fixture
def read_only(tmp_path, monkeypatch) -> Path:
    """A folder this user cannot write (0555; for root, whose writes ignore mode bits, ``access``
    answers as it would for anyone else)."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    if os.geteuid() == 0:
        real_access = os.access
        monkeypatch.setattr(os, "access", lambda path, mode, **kw: (
            False if Path(path) == folder and mode & os.W_OK else real_access(path, mode, **kw)))
    yield folder
    folder.chmod(0o755)


@pytest.mark.parametrize("command", COMMANDS)
def test_out_in_a_read_only_folder_is_refused_in_one_line(command, read_only, tmp_path) -> None:
    args = _commands(read_only / "run", tmp_path)[command]
    line = _one_error_line(_invoke(args), 2)
    assert line.startswith(f"error: --out {read_only}/run")
    assert line.endswith(f": cannot write in {read_only} (permission denied)")
    assert list(read_only.iterdir()) == []


def _refuse_writes(monkeypatch, name_part: str, code: int) -> None:
    """``Path.write_text`` of a file whose name contains ``name_part`` fails as the OS would (no file name,
    as a failing ``write`` reports it)."""
    real_write_text = pathlib.Path.write_text

    def write_text(self, *args, **kwargs):
        if name_part in self.name:
            raise OSError(code, os.strerror(code))
        return real_write_text(self, *args, **kwargs)

    monkeypatch.setattr(pathlib.Path, "write_text", write_text)


def _report_run(root: Path) -> Path:
    from aquajepa.evaluation.report_synthetic import synthetic_prediction_metrics

    run = root / "run"
    (run / "prediction").mkdir(parents=True)
    synthetic_prediction_metrics(seeds=(11,)).to_parquet(run / "prediction" / "metrics.parquet")
    return run


@pytest.mark.parametrize(("code", "exit_code"), [(errno.ENOSPC, 1), (errno.EDQUOT, 1), (errno.EACCES, 2),
                                                 (errno.EROFS, 2)])
def test_report_on_a_full_or_refusing_disk_fails_in_one_line_and_leaves_nothing(code, exit_code, tmp_path,
                                                                                 monkeypatch) -> None:
    run = _report_run(tmp_path)
    _refuse_writes(monkeypatch, "index.html", code)
    line = _one_error_line(_invoke(["report", run, "--draws", 20]), exit_code)
    assert line.startswith(f"error: {run}/") and "/index.html: " in line and os.strerror(code) in line
    assert ("free space and rerun" in line) == (exit_code == 1)
    assert sorted(p.name for p in run.iterdir()) == ["prediction"]  # no report, no build folder, no temporary


def test_collect_on_a_full_disk_names_the_store(tmp_path, monkeypatch) -> None:
    _refuse_writes(monkeypatch, "manifest.json", errno.ENOSPC)
    store = tmp_path / "store"
    line = _one_error_line(_invoke(["collect", "--out", store, "--episodes", 3, "--duration", 1,
                                    "--workers", 1, "--no-progress"]), 1)
    assert str(store) in line and "No space left on device; free space and rerun the same command" in line


def test_reproduce_on_a_full_disk_names_the_file(tmp_path, monkeypatch) -> None:
    _refuse_writes(monkeypatch, "preset.yaml", errno.ENOSPC)
    run = tmp_path / "run"
    line = _one_error_line(_invoke(["reproduce", "--preset", "smoke", "--out", run, "--quiet"]), 1)
    assert line.startswith(f"error: {run}/preset.yaml: No space left on device")


@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "-1", "0"])
@pytest.mark.parametrize(("command", "option"), [
    (["collect", "--episodes", 3, "--no-progress"], "--duration"),
    (["sim", "demo"], "--seconds"),
    (["train", "--method", "aquajepa_base", "--data", "."], "--lr"),
])
def test_non_finite_or_non_positive_numbers_are_invalid_input(command, option, value, tmp_path) -> None:
    out = tmp_path / "out"
    line = _one_error_line(_invoke([*command, "--out", out, option, value]), 2)
    assert line == f"error: {option}: must be a finite number > 0, got {float(value)}"
    assert not out.exists()


@pytest.mark.parametrize("key", ["data.duration", "closed_loop.duration", "train.learning_rate",
                                 "train.weight_decay"])
def test_preset_numbers_must_be_finite(key, tmp_path) -> None:
    run = tmp_path / "run"
    result = _invoke(["reproduce", "--preset", "smoke", "--out", run, "--set", f"{key}=.inf"])
    assert _one_error_line(result, 2).endswith(f"{key}: Input should be a finite number")
    assert not run.exists()


def test_collect_config_rejects_a_non_finite_duration() -> None:
    from aquajepa.data.collect import CollectConfig

    for value in (float("inf"), float("nan")):
        with pytest.raises(ValueError, match="duration must be a positive multiple of 0.1 s"):
            CollectConfig(episodes=3, duration=value)


def test_workers_above_the_cpus_are_capped_with_a_note(tmp_path, monkeypatch) -> None:
    import aquajepa.benchmark.runner
    import aquajepa.data.collect

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2})  # 3 CPUs in this process's mask
    assert cli_errors.available_cpus() == 3
    asked = {}

    def fake_collect(config, out, workers, progress):
        asked["collect"] = workers
        return {"rejections": [], "written": 0, "skipped": 3, "failed": 0, "seconds": 0.0,
                "incomplete_found": {}, "failed_ids": []}

    def fake_run_study(*args, workers, **kwargs):
        asked["benchmark"] = workers
        raise ValueError("stopped here")

    monkeypatch.setattr(aquajepa.data.collect, "collect", fake_collect)
    monkeypatch.setattr(aquajepa.benchmark.runner, "run_study", fake_run_study)
    note = "note: --workers 64 is more than the 3 CPU(s) available; using 3"
    result = _invoke(["collect", "--out", tmp_path / "store", "--episodes", 3, "--workers", 64, "--no-progress"])
    assert result.exit_code == 0 and result.stderr.strip() == note
    result = _invoke(["benchmark", "--models", tmp_path, "--study", "ensemble", "--out", tmp_path / "b",
                      "--workers", 64])
    assert result.exit_code == 2 and result.stderr.strip().splitlines() == [note, "error: stopped here"]
    assert asked == {"collect": 3, "benchmark": 3}
    result = _invoke(["reproduce", "--preset", "smoke", "--out", tmp_path / "run", "--workers", 64, "--dry-run"])
    assert result.exit_code == 0 and result.stderr.strip() == note
    assert _invoke(["collect", "--out", tmp_path / "s", "--workers", 3, "--no-progress"]).stderr == ""
    assert _one_error_line(_invoke(["collect", "--out", tmp_path / "s", "--workers", 0]), 2) == (
        "error: --workers: must be >= 1, got 0")
