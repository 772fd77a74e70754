"""The benchmark's error metrics on known answers, and `texbake bench --quick` end to end."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "texbake" / "bench.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("accuracy_vs_time", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_relative_rms_of_a_known_offset(bench):
    reference = np.full((6, 4, 4, 3), 2.0)
    weights = np.linspace(0.5, 1.5, 16).reshape(1, 4, 4, 1)
    assert bench.weighted_relative_rms(reference + 0.1, reference, weights) == pytest.approx(0.05)
    assert bench.weighted_relative_rms(reference, reference, weights) == 0.0
    # two texels of 2.0 with weights 1 and 3, an error of 1 on the heavy one:
    # sqrt(3 * 1) / sqrt(1 * 4 + 3 * 4) = sqrt(3) / 4
    two = np.array([2.0, 2.0])
    assert bench.weighted_relative_rms(two + [0.0, 1.0], two, np.array([1.0, 3.0])) == pytest.approx(np.sqrt(3) / 4)


def test_relative_max_and_angles(bench):
    assert bench.relative_max(np.array([1.0, 2.5]), np.array([1.0, 2.0])) == pytest.approx(0.25)
    a = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    b = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 2.0]])
    np.testing.assert_allclose(bench.angle_errors_degrees(a, b), [90.0, 0.0], atol=1e-12)


def test_cube_reference_of_a_constant_is_the_constant(bench):
    pano = np.full((16, 32, 3), 0.75, np.float32)
    np.testing.assert_allclose(bench.cube_reference(pano, 4, 4), 0.75, rtol=1e-6)


def test_cmft_copy_is_the_same_environment(bench):
    from texbake import conventions

    pano = bench.smooth_panorama(32, 64)
    copy = bench._to_cmft(pano)
    u, v = 0.3, 0.6
    x, y, z = conventions.openexr_uv_to_dir(u, v)
    u2, v2 = conventions.cmft_dir_to_uv(x, y, z)
    col, row = int(u * 64), int(v * 32)
    assert np.array_equal(pano[row, col], copy[int(v2 * 32), int(np.mod(u2, 1) * 64)])


@pytest.mark.slow
def test_bench_quick_writes_parseable_outputs_into_the_working_folder_never_into_the_checkout(tmp_path):
    """One quick run (45 s here) for both: without ``-o`` it writes ``./texbake-bench``, and
    what it writes parses."""
    import hashlib

    repo = Path(__file__).resolve().parents[1]
    watched = [repo / "README.md", *sorted((repo / "docs").glob("*"))]
    before = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in watched}
    result = subprocess.run([sys.executable, "-m", "texbake.cli", "bench", "--quick"], capture_output=True, text=True,
                            timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in watched} == before
    out = tmp_path / "texbake-bench"
    data = json.loads((out / "accuracy-vs-time.json").read_text())
    methods = {row["method"] for row in data["cube"]["accuracy"]}
    assert {"texbake nearest", "texbake bilinear", "texbake area"} <= methods
    assert all(row["rel_rms"] >= 0 and row["seconds"] > 0 for row in data["cube"]["accuracy"])
    assert {row["format"] for row in data["cube"]["formats"]} == {"rgba32f", "rgba16f", "b10g11r11", "rgb9e5"}
    assert {row["kernel"] for row in data["normalmap"]["accuracy"]} == {"central", "sobel", "scharr", "prewitt"}
    assert {row["noise"] for row in data["noise"]["octaves"]} == {"perlin", "simplex"}
    assert "pyfastnoisesimd" in data["noise"]["peers"]  # reported, even when missing
    text = (out / "accuracy-vs-time.md").read_text()
    assert text.startswith("# What accuracy costs in time") and "| texbake area |" in text
    assert "quick smoke run" in text
    assert (out / "accuracy-vs-time.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_update_docs_needs_a_source_checkout(bench, monkeypatch):
    from texbake.errors import ConfigError

    monkeypatch.setattr(bench, "source_checkout", lambda: None)
    with pytest.raises(ConfigError, match="--update-docs: texbake is not running from a source checkout"):
        bench.run(quick=True, update_docs=True)


def test_sections_update_the_previous_report_and_record_when(bench, tmp_path, monkeypatch):
    from texbake.errors import ConfigError

    calls = []
    fake = {name: (lambda quick, name=name: calls.append(name) or {"measured": name}) for name in bench.SECTIONS}
    monkeypatch.setattr(bench, "SECTIONS", fake)
    monkeypatch.setattr(bench, "_machine", lambda: {"cpu": "test"})
    written = []
    monkeypatch.setattr(bench, "write_report", lambda results, folder: written.append(dict(results)))
    with pytest.raises(ConfigError, match="holds no earlier report"):
        bench.run(quick=True, output=tmp_path, sections=["noise"])
    earlier = {name: {"old": name} for name in fake}
    (tmp_path / "accuracy-vs-time.json").write_text(json.dumps(dict(earlier, quick=False)))
    with pytest.raises(ConfigError, match="is not a quick report"):
        bench.run(quick=True, output=tmp_path, sections=["noise"])
    (tmp_path / "accuracy-vs-time.json").write_text(json.dumps(dict(earlier, quick=True, machine={"cpu": "older"})))
    with pytest.raises(ConfigError, match="expected some of"):
        bench.run(quick=True, output=tmp_path, sections=["nosuch"])
    results = bench.run(quick=True, output=tmp_path, sections=["noise", "cube"])
    assert calls == ["noise", "cube"]
    assert results["noise"] == {"measured": "noise"} and results["ibl"] == {"old": "ibl"}
    assert results["section_runs"]["ibl"] == "an earlier run"
    assert results["section_runs"]["noise"] == results["section_runs"]["cube"] != "an earlier run"
    # sections keep the CPU they were measured on: the report's machine is the latest run's
    assert results["section_hosts"] == dict({name: "older" for name in fake}, noise="test", cube="test")
    assert "ibl an earlier run on older" in bench._section_dates(results)
    assert "cube " in bench._section_dates(results) and "on test" in bench._section_dates(results)
    assert bench._section_dates({"section_runs": {"a": "x", "b": "x"}}) == ""
    same = dict(results, section_hosts={name: "test" for name in fake})
    assert " on " not in bench._section_dates(same)


def test_the_cli_writes_the_report_where_output_dir_says(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from texbake import bench
    from texbake.cli import main

    fake = {name: (lambda quick, name=name: {"measured": name}) for name in bench.SECTIONS}
    monkeypatch.setattr(bench, "SECTIONS", fake)
    monkeypatch.setattr(bench, "_machine", lambda: {"cpu": "test"})
    folders = []
    monkeypatch.setattr(bench, "write_report", lambda results, folder: folders.append(Path(folder)))
    result = CliRunner().invoke(main, ["bench", "--quick", "-o", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert folders == [tmp_path / "out"]


@pytest.mark.parametrize("inside", [True, False])
def test_the_cli_without_output_dir_never_writes_into_the_checkout(tmp_path, monkeypatch, inside):
    """From a folder in the source checkout the report goes to the user's cache folder (the
    bench writes there only when asked); from elsewhere to ./texbake-bench."""
    from click.testing import CliRunner

    from texbake import bench
    from texbake.cli import main

    repo = bench.source_checkout()
    assert repo is not None
    fake = {name: (lambda quick, name=name: {"measured": name}) for name in bench.SECTIONS}
    monkeypatch.setattr(bench, "SECTIONS", fake)
    monkeypatch.setattr(bench, "_machine", lambda: {"cpu": "test"})
    folders = []
    monkeypatch.setattr(bench, "write_report", lambda results, folder: folders.append(Path(folder)))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.chdir(repo / "docs" if inside else tmp_path)
    result = CliRunner().invoke(main, ["bench", "--quick"])
    assert result.exit_code == 0, result.output
    if inside:
        assert folders == [tmp_path / "cache" / "texbake" / "bench"]
        assert not (repo / "docs" / "texbake-bench").exists()
    else:
        assert [folder.resolve() for folder in folders] == [tmp_path / "texbake-bench"]
    assert str(folders[0]) in result.output


def test_the_cli_offers_every_section(bench):
    from texbake.cli import bench as command

    option = next(p for p in command.params if p.name == "sections")
    assert list(option.type.choices) == list(bench.SECTIONS)
