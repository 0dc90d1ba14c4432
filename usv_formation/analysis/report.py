"""The report of a recorded run, computed from its bag alone: ``usv-formation report BAG``.

Reads the bag (``usv_formation.ros.bag_reader.trajectory_from_bag``: odometry, expected
places, target-ship markers, the sim's status), and writes into the output folder:

- ``table4.md`` / ``table4.csv``: per follower and target ship, the minimum distance (n mile,
  and metres), the encounter angle, the follower's maximum and minimum speed (kn): the
  paper's Table 4 (definitions in :mod:`usv_formation.analysis.encounters`), with the paper's
  own figures beside ours for the Panama scenario;
- ``snapshots.png``: eight snapshots of the run in the manner of Fig. 13 (a)-(h);
- ``<scenario>.png``: the four panels (trajectories, speeds, rudder, formation error);
- ``report.json``: all of it, plus the outcome, collisions, minimum clearances and the
  spells outside the formation tolerance d_e^2 (Table 1).

No number in the report comes from anywhere but the bag (and the scenario file it names, for
the shore lines and ship names); the paper's Table 4 is printed as the paper's, for comparison.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

# The paper's Table 4 (section 4.4), for comparison only: minimum distance (n mile) and
# encounter angle (deg) per follower and ship, and each follower's max / min speed (kn).
PAPER_TABLE4 = {
    1: {"min_distance_nmi": [0.32, 0.37, 0.43, 0.27, 0.09], "encounter_angle_deg": [332.5, 294.7, 104.1, 1.7, 0.9],
        "max_speed_kn": 7.79, "min_speed_kn": 0.32},
    2: {"min_distance_nmi": [0.45, 0.43, 0.21, 0.11, 0.10], "encounter_angle_deg": [278.0, 3.9, 121.4, 358.2, 358.3],
        "max_speed_kn": 7.78, "min_speed_kn": 0.41},
    3: {"min_distance_nmi": [0.29, 0.13, 0.26, 0.17, 0.07], "encounter_angle_deg": [311.9, 2.8, 116.5, 355.4, 359.7],
        "max_speed_kn": 7.79, "min_speed_kn": 0.37},
}
PAPER_SHIPS = ["TS-01", "TS-02", "TS-03", "TS-04", "TS-05"]


def _fmt(x, nd=2) -> str:
    return "—" if x is None else f"{x:.{nd}f}"


def table4_markdown(table: dict, scenario_name: str, paper: bool) -> str:
    ships = [e["ship"] for e in table["followers"][0]["encounters"]] if table["followers"] else []
    lines = [f"## Table 4: encounters in `{scenario_name}`", "",
             "Minimum distance between each follower and each target ship (n mile; hull centre to USV), "
             "the encounter angle at that moment (relative bearing, deg clockwise from the follower's bow), "
             "and the follower's maximum / minimum speed over ground while under way (kn)."]
    if paper:
        lines += ["", "Each cell: **ours** / paper's. The paper's ship tracks are not public: ours are reconstructed "
                  "from Table 3's speeds and initial courses, placed by us (params/scenarios/panama.yaml), so the "
                  "two columns compare like encounters, not the same ones."]
    lines += [""]
    head = ["follower"] + [f"{s} distance (n mile)" for s in ships] + [f"{s} angle (deg)" for s in ships] \
        + ["max speed (kn)", "min speed (kn)"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in table["followers"]:
        i = row["follower"]
        ref = PAPER_TABLE4.get(i) if paper else None

        def both(ours, theirs, nd):
            return f"**{_fmt(ours, nd)}**" + (f" / {_fmt(theirs, nd)}" if ref is not None else "")

        cells = [f"Follower-{i:02d}"]
        for k, e in enumerate(row["encounters"]):
            cells.append(both(e["min_distance_nmi"], ref["min_distance_nmi"][k] if ref and k < 5 else None, 2))
        for k, e in enumerate(row["encounters"]):
            cells.append(both(e["encounter_angle_deg"], ref["encounter_angle_deg"][k] if ref and k < 5 else None, 1))
        cells.append(both(row["max_speed_kn"], ref["max_speed_kn"] if ref else None, 2))
        cells.append(both(row["min_speed_kn"], ref["min_speed_kn"] if ref else None, 2))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_table4_csv(table: dict, path: Path, paper: bool) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["follower", "ship", "min_distance_nmi", "min_distance_m", "time_s", "encounter_angle_deg",
                    "min_hull_clearance_m", "max_speed_kn", "min_speed_kn", "paper_min_distance_nmi",
                    "paper_encounter_angle_deg", "paper_max_speed_kn", "paper_min_speed_kn"])
        for row in table["followers"]:
            ref = PAPER_TABLE4.get(row["follower"]) if paper else None
            for k, e in enumerate(row["encounters"]):
                pk = ref is not None and e["ship"] in PAPER_SHIPS
                kk = PAPER_SHIPS.index(e["ship"]) if pk else None
                w.writerow([row["follower"], e["ship"], f"{e['min_distance_nmi']:.4f}", f"{e['min_distance_m']:.1f}",
                            f"{e['time_s']:.1f}", f"{e['encounter_angle_deg']:.1f}", f"{e['min_hull_clearance_m']:.1f}",
                            f"{row['max_speed_kn']:.2f}", f"{row['min_speed_kn']:.2f}",
                            ref["min_distance_nmi"][kk] if pk else "", ref["encounter_angle_deg"][kk] if pk else "",
                            ref["max_speed_kn"] if pk else "", ref["min_speed_kn"] if pk else ""])


def report_from_trajectory(traj, out_dir: str | Path, *, source: str = "", extra: dict | None = None) -> dict:
    """Write the report files of a run's :class:`~usv_formation.core.trajectory.Trajectory`; returns report.json's dict."""
    from .encounters import encounter_table, formation_excursions, ship_label
    from ..core.rewards import load_reward_params
    from ..core.trajectory import summarize
    from .plots import plot_run, plot_snapshots

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = traj.scenario
    a = traj.arrays()
    names = [s.name for s in sc.target_ships]
    if a["ships"].shape[1] != len(names):
        raise ValueError(f"the run has {a['ships'].shape[1]} target ships, scenario {sc.name!r} names {len(names)}")
    table = encounter_table(a["t"], a["eta"], a["nu"], a["ships"], names, sc.leader_goal, sc.cruise_speed,
                            sc.goal_radius)
    _, fp = load_reward_params()
    tolerance = float(fp.max_error)  # d_e^2
    summary = summarize(traj)
    report = {"scenario": sc.name, "source": source, **summary,
              "formation_tolerance": formation_excursions(a["t"], a["follower_error"], tolerance),
              "table4": table, **(extra or {})}
    # the paper's figures go beside ours only for its own five ships (an AIS import keeps the
    # scenario's name but brings other ships)
    paper = sc.name == "panama" and [ship_label(n) for n in names] == PAPER_SHIPS
    (out / "table4.md").write_text(table4_markdown(table, sc.name, paper))
    write_table4_csv(table, out / "table4.csv", paper)
    report["snapshots"] = str(plot_snapshots(traj, out / "snapshots.png", clock_start=sc.start_clock))
    report["plot"] = str(plot_run(traj, out / f"{sc.name}.png"))
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float))
    return report


def report_from_bag(bag: str | Path, out_dir: str | Path, scenario: str | None = None, extra: dict | None = None) -> dict:
    """The report of a recorded run; ``scenario`` overrides the one the bag's status names;
    ``extra`` (facts the bag does not hold, e.g. the run's disturbance) goes into report.json."""
    from ..ros.bag_reader import trajectory_from_bag

    traj = trajectory_from_bag(bag, scenario)
    return report_from_trajectory(traj, out_dir, source=str(bag), extra=extra)


def print_report(report: dict, echo=print) -> None:
    tol = report["formation_tolerance"]
    echo(f"scenario {report['scenario']}: {report['outcome']} after {report['time_s']:.1f} s")
    echo(f"  min clearance: leader {report['min_clearance_leader_m']:.1f} m, followers "
         + ", ".join(f"{x:.1f}" for x in report["min_clearance_followers_m"]) + " m")
    for ex in tol["excursions"]:
        end = "end of run" if ex["end_s"] is None else f"{ex['end_s']:.1f} s"
        echo(f"  outside d_e^2 = {tol['tolerance_m']:.1f} m: {ex['start_s']:.1f} s to {end}, max {ex['max_error_m']:.2f} m "
             f"(followers {ex['followers']})")
    echo("  final formation error: " + ", ".join(f"{x:.2f}" for x in tol["final_error_m"]) + " m"
         + (" (within tolerance)" if tol["within_tolerance_at_end"] else " (OUTSIDE tolerance)"))
    for row in report["table4"]["followers"]:
        enc = ", ".join(f"{e['ship']} {e['min_distance_nmi']:.2f} nmi @ {e['encounter_angle_deg']:.0f} deg"
                        for e in row["encounters"])
        echo(f"  Follower-{row['follower']:02d}: {enc}; speed {row['min_speed_kn']:.2f}-{row['max_speed_kn']:.2f} kn")


__all__ = ["PAPER_TABLE4", "report_from_bag", "report_from_trajectory", "print_report", "table4_markdown"]
