"""bench/_json_out.py: the one way the bench scripts write their --json reports."""

import json

import pytest
from conftest import load_script  # test/ is on sys.path under pytest

write_json = load_script("bench/_json_out.py").write_json


def test_writes_the_report_with_its_folders(tmp_path, capsys):
    path = tmp_path / "a" / "b" / "report.json"
    assert write_json(path, {"x": [1, 2.5], "y": None}) == path
    assert json.loads(path.read_text()) == {"x": [1, 2.5], "y": None}
    assert f"wrote {path}" in capsys.readouterr().out
    assert sorted(p.name for p in path.parent.iterdir()) == ["report.json"]  # no temporary file left


def test_no_path_writes_nothing(tmp_path, capsys):
    assert write_json(None, {"x": 1}) is None and write_json("", {"x": 1}) is None
    assert capsys.readouterr().out == "" and list(tmp_path.iterdir()) == []


def test_a_failed_write_leaves_the_report_before_it_whole(tmp_path):
    path = tmp_path / "report.json"
    write_json(path, {"run": 1}, say=False)
    with pytest.raises(TypeError):
        write_json(path, {"run": 2, "bad": object()}, say=False)
    assert json.loads(path.read_text()) == {"run": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_default_turns_numpy_scalars_into_numbers(tmp_path):
    np = pytest.importorskip("numpy")
    path = tmp_path / "r.json"
    write_json(path, {"v": np.float32(0.5)}, default=float, say=False)
    assert json.loads(path.read_text()) == {"v": 0.5}
