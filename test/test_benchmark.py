"""`usv-formation benchmark --budget smoke` produces every file it promises, well formed.

One smoke run (a few minutes on two cores: tiny training, 3 episodes per Fig. 9 cell, the
three scripted scenarios as ROS processes for 25 s of simulated time each) is shared by the
tests of this module."""

from ros_domains import module_domain  # noqa: E402  (test/ is on sys.path)
import csv
import json
import math
import struct
from pathlib import Path

import pytest

from usv_formation.analysis import benchmark as bm
from usv_formation.cli import main

REPO = Path(__file__).resolve().parents[1]
DOMAIN = module_domain(74)  # this module's own ROS_DOMAIN_ID (conftest's fixtures follow it)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "smoke"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROS_DOMAIN_ID", str(DOMAIN))
        mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        mp.delenv("ROS_STATIC_PEERS", raising=False)
        mp.setenv("ROS_LOG_DIR", str(out.parent / "ros_log"))
        rc = main(["benchmark", "--budget", "smoke", "--out", str(out), "--no-progress"])
    return out, rc


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _png_ok(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    w, h = struct.unpack(">II", data[16:24])
    assert w > 300 and h > 200 and len(data) > 10_000, path


def _number(v) -> float:
    x = float(v)
    assert math.isfinite(x), v
    return x


def test_smoke_run_succeeds_and_writes_manifest_and_summary(smoke):
    out, rc = smoke
    assert rc == 0, (out / "manifest.json").read_text()
    man = json.loads((out / "manifest.json").read_text())
    assert man["budget"]["name"] == "smoke" and man["budget"] == json.loads(json.dumps(bm.asdict(bm.BUDGETS["smoke"])))
    assert man["command"].startswith("usv-formation benchmark") and "--budget smoke" in man["command"]
    assert "code_version" in man  # git describe, None outside a git checkout
    assert set(man["parts"]) == set(bm.PARTS)
    for part, info in man["parts"].items():
        assert info["wall_s"] >= 0, part
    for s in man["skipped"]:
        assert s["reason"] and s["kind"] == "unavailable", s  # nothing failed unexpectedly
    summary = (out / "summary.md").read_text()
    for name in ("fig7_training.png", "fig8_6_followers.png", "fig9_leader.png", "fig10_hexagon/hexagon.png",
                 "fig11_triangle_static/triangle_static.png", "fig12_six_dynamic/six_dynamic.png"):
        assert f"]({name})" in summary, name


def test_training_curves(smoke):
    out, _ = smoke
    man = json.loads((out / "manifest.json").read_text())
    skipped = {s["method"] for s in man["skipped"] if s["part"] in ("fig7", "fig8")}
    rows = _rows(out / "fig7_training.csv")
    assert set(rows[0]) == set(bm.TRAIN_COLUMNS)
    for method, _ in bm.TRAIN_LEADER:
        mine = [r for r in rows if r["method"] == method]
        assert mine or method in skipped, method
        for r in mine:
            assert int(r["steps"]) > 0
            if int(r["episodes"]) == 0:  # no episode has ended yet: no statistics, not made-up ones
                assert r["success_rate"] == "" and r["return"] == ""
            else:
                assert 0 <= _number(r["success_rate"]) <= 1 and _number(r["return"]) == float(r["return"])
    # Fig. 7 is a race over the same number of episodes: every learner reaches the budget's count
    for method, _ in bm.TRAIN_LEADER:
        mine = [r for r in rows if r["method"] == method]
        if mine:
            assert int(mine[-1]["episodes"]) >= bm.BUDGETS["smoke"].leader_episodes, method
    for run in man["parts"]["fig7"]["runs"].values():
        assert run["episodes"] >= bm.BUDGETS["smoke"].leader_episodes, run
    _png_ok(out / "fig7_training.png")
    rows = _rows(out / "fig8_training.csv")
    for n in bm.FOLLOWER_COUNTS:
        for _, method, _ in bm.TRAIN_FOLLOWER:
            mine = [r for r in rows if r["method"] == method and int(r["followers"]) == n]
            assert mine, (method, n)
            assert int(mine[-1]["episodes"]) >= bm.BUDGETS["smoke"].follower_episodes
        _png_ok(out / f"fig8_{n}_followers.png")
    for key, seeds in man["parts"]["fig8"]["models"].items():
        assert all(Path(p).exists() and Path(p).with_suffix(".json").exists() for p in seeds.values()), key
    # the shipped 6-follower models' own training curves (their history files), both critics
    shipped = _rows(out / "fig8_shipped_training.csv")
    assert {r["method"] for r in shipped} == {"mha_mappo", "mappo"}
    for method in ("mha_mappo", "mappo"):  # the whole curve, to the shipped model's last episode
        hist = json.loads((REPO / "usv_formation" / "models" / f"{method}_6_followers.history.json").read_text())
        assert max(int(r["episodes"]) for r in shipped if r["method"] == method) == hist[-1]["episodes"] > 1000
    _png_ok(out / "fig8_shipped_6_followers.png")


@pytest.mark.parametrize("name, methods", [
    ("fig9_leader", [m for m, _, _ in bm.LEADER_METHODS]),
    ("fig9_follower_models", ["mha_mappo"] * len(bm.FOLLOWER_COUNTS)),
    ("fig9_follower_methods", [m for m, _ in bm.FOLLOWER_METHODS]),
])
def test_fig9_tables(smoke, name, methods):
    out, _ = smoke
    rows = _rows(out / f"{name}.csv")
    assert set(rows[0]) == set(bm.FIG9_COLUMNS)
    # a row per method x obstacle count, 1..10, in order
    assert len(rows) == len(methods) * len(bm.OBSTACLES)
    labels = list(dict.fromkeys(r["label"] for r in rows))
    assert len(labels) == len(methods)
    for label in labels:
        assert [int(r["obstacles"]) for r in rows if r["label"] == label] == list(bm.OBSTACLES)
    assert [r["method"] for r in rows[::len(bm.OBSTACLES)]] == methods
    ok = 0
    for r in rows:
        if r["status"] == "skipped":
            assert r["reason"] and r["success_rate"] == "" and r["navigation_time_s"] == "", r
            continue
        assert r["status"] == "ok" and int(r["episodes"]) == bm.BUDGETS["smoke"].fig9_episodes
        ok += 1
        assert 0 <= _number(r["success_rate"]) <= 1 and 0 <= _number(r["collision_rate"]) <= 1
        if float(r["success_rate"]) > 0:
            assert _number(r["navigation_time_s"]) > 0
        else:
            assert r["navigation_time_s"] == ""  # no successful episode: no navigation time, not a made-up one
    assert ok, "every method of the table was skipped"
    seeds = {int(r["seed"]) for r in rows}
    assert seeds == {bm.LEADER_SEED_BASE if name == "fig9_leader" else bm.FOLLOWER_SEED_BASE}
    md = (out / f"{name}.md").read_text()
    assert md.count("| method | 1 | 2 | 3 | 4 | 5 | 6 | 7 | 8 | 9 | 10 |") == 3
    for label in labels:
        assert f"| {label} |" in md
    _png_ok(out / f"{name}.png")


@pytest.mark.parametrize("part", ["fig10", "fig11", "fig12"])
def test_ros_scenarios_recorded(smoke, part):
    from usv_formation.ros.bag_reader import read_bag, trajectory_from_bag

    out, _ = smoke
    scenario, folder, _ = bm.SCENARIOS[part]
    d = out / folder
    s = json.loads((d / "summary.json").read_text())
    assert s["scenario"] == scenario and s["outcome"] in ("success", "collision", "timeout")
    assert s["time_s"] <= bm.BUDGETS["smoke"].ros_duration_s + 1e-6
    assert s["follower_policy"] == "mha_mappo" and s["leader_policy"] in ("gppo", "los")
    bag = read_bag(d / "bag")
    for topic in ("/leader/odom", "/follower_1/odom", "/follower_1/cmd", "/formation/expected", "/clock"):
        assert len(bag[topic]) > 20, topic
    traj = trajectory_from_bag(d / "bag", str(d / f"{scenario}.yaml"))
    assert traj.arrays()["t"][-1] > 10.0
    _png_ok(d / f"{scenario}.png")


def test_resume_reuses_finished_cells_and_results_document(smoke, tmp_path):
    out, _ = smoke
    classical = lambda: [r for r in _rows(out / "fig9_leader.csv") if r["method"] in ("apf", "dwa", "los")]  # noqa: E731
    before = classical()
    assert main(["benchmark", "--budget", "smoke", "--out", str(out), "--only", "fig9", "--resume", "--no-progress"]) == 0
    # the same rows, wall times included: reused, not evaluated again (cells of a learned method are
    # evaluated again when its model file changed since, so only the classical ones are compared)
    assert classical() == before and len(before) == 3 * len(bm.OBSTACLES)
    doc = tmp_path / "docs" / "results.md"
    assert main(["benchmark", "--out", str(out), "--write-results", str(doc)]) == 0
    text = doc.read_text()
    assert "--budget smoke" in text and "Fig. 9a-b" in text and "Figs. 10-12" in text
    import re

    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert len(links) >= 11
    for link in links:
        assert (doc.parent / link).exists(), link


def test_write_results_keeps_the_hand_written_blocks(smoke, tmp_path, capsys):
    """A regenerated docs/results.md keeps the blocks marked as kept where they stood, and refuses a
    kept block that holds a section the run writes too."""
    from usv_formation.analysis.kept_blocks import BEGIN, END

    out, _ = smoke
    doc = tmp_path / "results.md"
    assert main(["benchmark", "--out", str(out), "--write-results", str(doc)]) == 0
    fig9 = "## Fig. 9: success rate and navigation time against dynamic obstacles"
    first = doc.read_text()
    assert fig9 in first
    note = f"{BEGIN}\nWhat Fig. 9 shows, written by hand.\n{END}\n\n"
    doc.write_text(first.replace(fig9, note + fig9, 1))
    assert main(["benchmark", "--out", str(out), "--write-results", str(doc)]) == 0
    second = doc.read_text()
    assert second == first.replace(fig9, note + fig9, 1)  # the note is back, once, and nothing else moved
    ros = next(line for line in second.splitlines() if line.startswith("## Figs. 10-12"))
    doc.write_text(second + f"\n{BEGIN}\n{ros}\nan old section\n{END}\n")
    assert main(["benchmark", "--out", str(out), "--write-results", str(doc)]) == 2
    assert f"holds the heading {ros!r}, which this run writes too" in capsys.readouterr().err


def test_fig9_trained_models_are_those_of_this_run(smoke, tmp_path):
    out, _ = smoke
    (tmp_path / "copy").mkdir()  # the manifest (with the models' paths) in a folder of its own: the run's stays as it is
    (tmp_path / "copy" / "manifest.json").write_text((out / "manifest.json").read_text())
    run = bm.Benchmark(bm.BUDGETS["smoke"], tmp_path / "copy", parts=["fig9"], fig9_models="trained", resume=True,
                       progress=False)
    assert run._leader_model("gppo") == (str(out / "fig7" / "gppo_seed0.pt"), None)
    assert run._follower_model("mappo", 3) == (str(out / "fig8" / "mappo_3_followers_seed0.pt"), None)
    assert run._leader_model("apf") == (None, None)
    empty = bm.Benchmark(bm.BUDGETS["smoke"], tmp_path / "empty", parts=["fig9"], fig9_models="trained", progress=False)
    model, missing = empty._leader_model("gppo")
    assert model is None and "run fig7 first" in missing


@pytest.mark.parametrize("argv, message", [
    (["--budget", "huge"], f"allowed: {list(bm.BUDGETS)}"),
    (["--only", "fig7,fig13"], "unknown part(s) ['fig13']"),
    (["--episodes", "0"], "--episodes must be >= 1"),
])
def test_bad_input_is_a_clear_error(argv, message, tmp_path, capsys):
    assert main(["benchmark", "--out", str(tmp_path / "x"), *argv]) == 2
    assert message in capsys.readouterr().err


def test_write_results_needs_a_benchmark_folder(tmp_path, capsys):
    assert main(["benchmark", "--out", str(tmp_path), "--write-results", str(tmp_path / "r.md")]) == 2
    assert "holds no manifest.json" in capsys.readouterr().err


def test_ranking_checks_the_paper_claims_from_the_csv(tmp_path):
    """The ranking in docs/results.md is computed from the Fig. 9 CSV, and says when a claim
    cannot be checked instead of calling it true."""
    from usv_formation.analysis.benchmark import ranking_markdown

    head = "figure,method,label,obstacles,episodes,success_rate,status\n"
    rows = ["fig9_leader,gppo,G-PPO,10,500,0.9,ok", "fig9_leader,sac,SAC,10,500,0.95,ok",
            "fig9_leader,ddpg,DDPG,10,500,0.4,ok", "fig9_leader,apf,APF,10,500,0.6,ok",
            "fig9_leader,dwa,DWA,10,500,0.7,ok", "fig9_leader,gppo,G-PPO,1,500,1.0,ok"]
    (tmp_path / "fig9_leader.csv").write_text(head + "\n".join(rows) + "\n")
    (tmp_path / "fig9_follower_methods.csv").write_text(
        head + "fig9_follower_methods,mha_mappo,MHA-MAPPO,10,500,0.2,ok\nfig9_follower_methods,mappo,MAPPO,10,500,0.1,ok\n")
    text = "\n".join(ranking_markdown(tmp_path))
    assert "SAC 0.950 > G-PPO 0.900 > DWA 0.700 > APF 0.600 > DDPG 0.400" in text
    assert "does not hold here: it beats DDPG, APF, DWA; it does not beat SAC" in text
    assert "claim for MHA-MAPPO cannot be checked: no result for forca, fapf" in text


def test_resume_of_a_copied_folder_reuses_its_ros_runs(smoke, tmp_path):
    """A benchmark folder copied elsewhere resumes: the stored ROS results point into the
    original folder, and the copy's own bag and plot are the ones listed, not run again."""
    import shutil

    out, _ = smoke
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    bag_mtime = (copy / "fig11_triangle_static" / "bag").stat().st_mtime_ns
    assert main(["benchmark", "--budget", "smoke", "--out", str(copy), "--only", "fig11", "--resume",
                 "--no-progress"]) == 0
    assert (copy / "fig11_triangle_static" / "bag").stat().st_mtime_ns == bag_mtime  # reused
    files = json.loads((copy / "manifest.json").read_text())["parts"]["fig11"]["files"]
    assert files[0] == "fig11_triangle_static/bag" and all((copy / f).exists() for f in files)
