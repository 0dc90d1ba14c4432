"""AIS import (usv_formation/ais/importer.py, ``usv-formation ais-import``) on small files made here.

NMEA sentences are built with pyais' encoder, so that the decode path is the real one; the
broken lines are broken by hand. Expected values are worked by hand in the comments.
"""

from __future__ import annotations

import json
import math
from datetime import datetime, timezone

import numpy as np
import pyais
import pytest
import yaml

from usv_formation.cli import main
from usv_formation import ais
from usv_formation.core.scenario import load_scenario

T0 = datetime(2024, 3, 2, 19, 16, tzinfo=timezone.utc).timestamp()  # 1709406960
HEADER = ("MMSI,BaseDateTime,LAT,LON,SOG,COG,Heading,VesselName,IMO,CallSign,VesselType,Status,"
          "Length,Width,Draft,Cargo,TransceiverClass")


def iso(t: float) -> str:
    return datetime.fromtimestamp(t, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")


def row(mmsi, t, lat, lon, sog=10.0, cog=0.0, heading=511, name="EVER TEST", length=200, width=32):
    return (f"{mmsi},{iso(t)},{lat},{lon},{sog},{cog},{heading},{name},IMO1234567,CALL,70,0,"
            f"{length},{width},10.0,70,A")


def write_csv(path, rows):
    path.write_text("\n".join([HEADER, *rows]) + "\n")
    return path


def tagged(sentence: str, t: float) -> str:
    tag = pyais.TagBlock.create(receiver_timestamp=str(int(t))).decode()
    return f"\\{tag}\\{sentence}"


def position(mmsi, t, lat, lon, msg_type=1, speed=10.0, course=0.0, heading=0):
    [s] = pyais.encode_dict({"type": msg_type, "mmsi": mmsi, "lat": lat, "lon": lon, "speed": speed,
                             "course": course, "heading": heading}, sentence_type="VDM")
    return tagged(s, t)


def static5(mmsi, name="EVER TEST", bow=150, stern=50, port=15, starboard=17, seq_id=1):
    return pyais.encode_dict({"type": 5, "mmsi": mmsi, "shipname": name, "to_bow": bow, "to_stern": stern,
                              "to_port": port, "to_starboard": starboard}, sentence_type="VDM", seq_id=seq_id)


# ------------------------------------------------------------------ conversions, worked by hand


def test_course_to_enu_yaw_hand_worked():
    # yaw = 90 deg - COG, counter-clockwise from east, wrapped into [-180, 180)
    assert ais.course_to_yaw(0.0) == pytest.approx(math.pi / 2)  # north
    assert ais.course_to_yaw(90.0) == pytest.approx(0.0)  # east
    assert ais.course_to_yaw(180.0) == pytest.approx(-math.pi / 2)  # south
    assert abs(ais.course_to_yaw(270.0)) == pytest.approx(math.pi)  # west: -pi (the wrap's closed end)
    # 90 - 298.1 = -208.1 deg = 151.9 deg = 2.65115 rad (north-west-by-west, into the second quadrant)
    assert ais.course_to_yaw(298.1) == pytest.approx(math.radians(151.9))
    assert ais.course_to_yaw(298.1) == pytest.approx(2.651155, abs=1e-6)
    np.testing.assert_allclose(ais.course_to_yaw(np.array([45.0, 315.0])), [math.pi / 4, 3 * math.pi / 4])


def test_enu_projection_hand_worked():
    # 0.01 deg north of (0, 0): the meridian radius at the equator is M = a (1 - e^2)
    # = 6378137 * 0.99330562 = 6335439.3 m; M * 0.01 deg = 6335439.3 * 1.745329e-4 = 1105.74 m
    east, north = ais.project_enu(0.01, 0.0, 0.0, 0.0)
    assert north == pytest.approx(1105.74, abs=0.01)
    assert east == pytest.approx(0.0, abs=1e-6)
    # 0.01 deg east on the equator: a * 1.745329e-4 = 1113.19 m
    east, north = ais.project_enu(0.0, 0.01, 0.0, 0.0)
    assert east == pytest.approx(1113.19, abs=0.01)
    assert north == pytest.approx(0.0, abs=0.01)  # the tangent plane drops 0.1 m of "up", not north
    # at 9 deg N (Panama): M = a (1 - e^2) / (1 - e^2 sin^2 9deg)^1.5 = 6335439.3 / 0.999754 = 6336996 m
    # -> 0.01 deg = 1106.01 m; east: N = a / (1 - e^2 sin^2 9deg)^0.5 = 6378137 / 0.999918 = 6378660 m,
    # N cos(9 deg) = 6378660 * 0.987688 = 6300128 m -> 0.01 deg = 1099.58 m
    east, north = ais.project_enu(9.01, -79.5, 9.0, -79.5)
    assert north == pytest.approx(1106.01, abs=0.02)
    east, north = ais.project_enu(9.0, -79.49, 9.0, -79.5)
    assert east == pytest.approx(1099.58, abs=0.02)


def test_parse_utc_naive_is_utc():
    assert ais.parse_utc("2024-03-02T19:16:00") == T0
    assert ais.parse_utc("2024-03-02T14:16:00-05:00") == T0
    with pytest.raises(ValueError, match="--start 'yesterday' is not an ISO 8601"):
        ais.parse_utc("yesterday", "--start")


# ------------------------------------------------------------------ CSV


def test_csv_bad_rows_are_reported_with_their_line_numbers(tmp_path):
    path = write_csv(tmp_path / "a.csv", [
        row(372000000, T0, 9.0, -79.5),                    # line 2
        "this is not a csv row",                            # line 3
        row(372000000, T0 + 10, 91.0, -79.5),               # line 4: lat 91 = not available
        row(372000000, T0 + 20, 9.0, 181.0),                # line 5: lon 181 = not available
        "",                                                 # line 6: blank, ignored
        row(372000000, T0 + 30, 95.0, -79.5),               # line 7: out of range
        row("37200000X", T0 + 40, 9.0, -79.5),              # line 8: bad MMSI
        row(372000000, T0 + 50, 9.0, -79.5).replace(iso(T0 + 50), "2024-13-45 25:00"),  # line 9: bad time
        row(372000000, T0 + 60, 9.0, -79.5, sog=102.3, cog=360.0),  # line 10: not-available codes: kept
        row(372000000, T0 + 70, 9.0, -79.5, cog=400.0),     # line 11: impossible COG: reported, kept
        row(372000000, T0 + 80, 9.0, -79.5, sog="fast"),    # line 12: not a number: skipped
    ])
    read = ais.read_ais_csv(path)
    got = {i.line: i.message for i in read.issues}
    assert sorted(got) == [3, 4, 5, 7, 8, 9, 11, 12]
    assert "expected 17 fields" in got[3]
    assert "not available" in got[4] and "not available" in got[5]
    assert "latitude 95 outside [-90, 90]" in got[7]
    assert "MMSI" in got[8] and "BaseDateTime" in got[9]
    assert "COG 400" in got[11] and "position kept" in got[11]
    assert "SOG 'fast'" in got[12]
    assert all(i.source == str(path) for i in read.issues)
    assert [p.line for p in read.positions] == [2, 10, 11]
    kept = {p.line: p for p in read.positions}
    assert kept[10].sog_mps is None and kept[10].course_yaw is None  # no value, none invented
    assert kept[2].course_yaw == pytest.approx(math.pi / 2)  # COG 0 -> north
    assert kept[2].sog_mps == pytest.approx(10 * 1852 / 3600)
    assert read.stats["sog_not_available"] == 1 and read.stats["cog_not_available"] == 1


def test_missing_csv_columns_are_refused(tmp_path):
    path = tmp_path / "b.csv"
    path.write_text("MMSI,LAT,LON\n1,2,3\n")
    with pytest.raises(ValueError, match=r"lacks the column\(s\) \['BASEDATETIME'\]"):
        ais.read_ais_csv(path)


def test_interpolation_midpoint_and_grid(tmp_path):
    # fixes at t = 0 and 25 s; a 10 s grid gives t = 0, 10, 20 at 0, 0.4 and 0.8 of the way
    path = write_csv(tmp_path / "a.csv", [row(372000000, T0, 9.0, -79.5), row(372000000, T0 + 25, 9.001, -79.499)])
    res = ais.import_ais([path], origin=(9.0, -79.5), resample_s=10.0)
    [track] = res.tracks
    np.testing.assert_allclose(track.times, [0.0, 10.0, 20.0])
    end = ais.project_enu(9.001, -79.499, 9.0, -79.5)
    np.testing.assert_allclose(track.xy, [[0.0, 0.0], 0.4 * end, 0.8 * end], atol=1e-9)
    # course interpolation blends the unit vectors: COG 0 and 0 stays north
    np.testing.assert_allclose(track.course_yaw, math.pi / 2)
    # --resample 0 keeps the fixes' own times
    [raw] = ais.import_ais([path], origin=(9.0, -79.5), resample_s=0.0).tracks
    np.testing.assert_allclose(raw.times, [0.0, 25.0])


def test_gap_splits_the_track_and_is_reported(tmp_path):
    rows = [row(372000000, T0 + t, 9.0 + 1e-5 * t, -79.5) for t in (0, 10, 20)]
    rows += [row(372000000, T0 + t, 9.0 + 1e-5 * t, -79.5) for t in (200, 210, 220)]  # line 5 starts after 180 s
    path = write_csv(tmp_path / "a.csv", rows)
    res = ais.import_ais([path], resample_s=10.0, max_gap_s=120.0)
    assert [t.name for t in res.tracks] == ["mmsi_372000000_part1", "mmsi_372000000_part2"]
    np.testing.assert_allclose(res.tracks[0].times, [0, 10, 20])
    np.testing.assert_allclose(res.tracks[1].times, [200, 210, 220])  # no sample inside the gap
    [gap] = [i for i in res.issues if "max-gap" in i.message]
    assert gap.line == 5 and "180 s without a fix" in gap.message and "not bridged" in gap.message
    # a longer --max-gap bridges it: one track
    assert [t.name for t in ais.import_ais([path], max_gap_s=200.0).tracks] == ["mmsi_372000000"]


def test_filters_time_area_mmsi(tmp_path):
    rows = [row(372000000, T0 + t, 9.0, -79.5 + 1e-5 * t) for t in range(0, 100, 10)]
    rows += [row(352000001, T0 + t, 9.5, -79.0 + 1e-5 * t) for t in range(0, 100, 10)]
    path = write_csv(tmp_path / "a.csv", rows)
    both = ais.import_ais([path])
    assert [t.mmsi for t in both.tracks] == [352000001, 372000000]
    by_mmsi = ais.import_ais([path], keep=ais.AisFilter(mmsi=frozenset({352000001})))
    assert [t.mmsi for t in by_mmsi.tracks] == [352000001]
    assert by_mmsi.stats["filtered_mmsi"] == 10
    by_area = ais.import_ais([path], keep=ais.AisFilter(bbox=(8.9, -79.6, 9.1, -79.4)))
    assert [t.mmsi for t in by_area.tracks] == [372000000]
    assert by_area.settings["origin_lat"] == pytest.approx(9.0) and by_area.settings["origin_lon"] == pytest.approx(-79.5)
    window = ais.import_ais([path], keep=ais.AisFilter(start=T0 + 30, end=T0 + 60))
    for t in window.tracks:  # times from the window start
        np.testing.assert_allclose(t.times, [0, 10, 20, 30])
    with pytest.raises(ValueError, match="time window is empty"):
        ais.AisFilter(start=T0, end=T0)
    with pytest.raises(ValueError, match="bbox latitudes"):
        ais.AisFilter(bbox=(9.1, -79.6, 8.9, -79.4))


def test_ship_without_size_is_left_out_unless_a_size_is_given(tmp_path):
    rows = [row(372000000, T0 + t, 9.0, -79.5 + 1e-5 * t) for t in (0, 10, 20)]
    rows += [row(352000001, T0 + t, 9.0, -79.4 + 1e-5 * t, length="", width="") for t in (0, 10, 20)]  # lines 5-7
    path = write_csv(tmp_path / "a.csv", rows)
    res = ais.import_ais([path])
    assert [t.mmsi for t in res.tracks] == [372000000]
    [nosize] = [i for i in res.issues if "no length and beam" in i.message]
    assert nosize.line == 5 and "left out" in nosize.message
    given = ais.import_ais([path], default_size=(30.0, 8.0))
    ship = next(t for t in given.tracks if t.mmsi == 352000001)
    assert (ship.length, ship.beam, ship.size_from) == (30.0, 8.0, "default-size")
    assert any("--default-size 30,8" in i.message for i in given.issues)


def test_duplicates_and_stray_fix(tmp_path):
    rows = [row(372000000, T0 + t, 9.0 + 1e-5 * t, -79.5) for t in range(0, 60, 10)]  # lines 2-7
    rows.insert(2, row(372000000, T0 + 10, 9.0 + 1e-4, -79.5))         # line 4: a second receiver's copy
    rows.insert(3, row(372000000, T0 + 10, 9.01, -79.5))               # line 5: same time, 1 km away
    rows[5] = row(372000000, T0 + 30, 9.05, -79.5)                      # line 7: 5 km off in 10 s
    path = write_csv(tmp_path / "a.csv", rows)
    res = ais.import_ais([path], resample_s=0.0)
    msgs = {i.line: i.message for i in res.issues}
    assert sorted(msgs) == [5, 7]
    assert "second fix" in msgs[5] and "stray fix" in msgs[7]
    assert res.stats["duplicate_times"] == 2
    [track] = res.tracks
    np.testing.assert_allclose(track.times, [0, 10, 20, 40, 50])


def test_nothing_usable_is_refused(tmp_path):
    path = write_csv(tmp_path / "a.csv", [row(372000000, T0, 91.0, -79.5), "garbage"])
    with pytest.raises(ValueError, match="nothing usable.*a.csv:2: position not available"):
        ais.import_ais([path])


# ------------------------------------------------------------------ NMEA


def test_nmea_decode_fragments_times_and_broken_lines(tmp_path):
    good = position(372000000, T0, 9.0, -79.5, course=298.1)
    frag1, frag2 = static5(372000000)
    [untimed] = pyais.encode_dict({"type": 1, "mmsi": 372000000, "lat": 9.001, "lon": -79.5, "speed": 10.0,
                                   "course": 0.0, "heading": 0})
    lines = [
        good,                                               # 1
        frag1,                                              # 2: type 5, two fragments
        frag2,                                              # 3
        "2024-03-02T19:16:30Z " + untimed,                  # 4: leading ISO time
        untimed + ",1709406995",                            # 5: trailing unix time
        untimed,                                            # 6: no time: skipped
        "garbage line",                                     # 7
        untimed[:-2] + "00",                                # 8: bad checksum
        position(372000000, T0 + 40, 91.0, -79.5),          # 9: lat 91
        frag2,                                              # 10: fragment 2 alone
        "# a comment",                                      # 11
        "",                                                 # 12
        position(352000001, T0 + 50, 9.002, -79.5, msg_type=18),  # 13: class B
        "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A",  # 14: not AIS, ignored
        static5(352000002, seq_id=3)[0],                    # 15: fragment 1 whose fragment 2 never comes
    ]
    path = tmp_path / "a.nmea"
    path.write_text("\n".join(lines) + "\n")
    read = ais.read_ais_nmea(path)
    got = {i.line: i.message for i in read.issues}
    assert sorted(got) == [6, 7, 8, 9, 10, 15]
    assert "without a time" in got[6]
    assert "not an NMEA sentence" in got[7]
    assert "bad checksum" in got[8]
    assert "not available" in got[9]
    assert "fragment 2 of 2 without" in got[10]
    assert "incomplete" in got[15]
    times = {p.line: p.time for p in read.positions}
    assert times == {1: T0, 4: T0 + 30, 5: 1709406995.0, 13: T0 + 50}
    first = next(p for p in read.positions if p.line == 1)
    assert first.course_yaw == pytest.approx(math.radians(151.9))  # COG 298.1, converted at import
    assert first.sog_mps == pytest.approx(10 * 1852 / 3600)
    [static] = [s for s in read.statics if s.mmsi == 372000000]
    assert (static.length, static.beam, static.name, static.line) == (200.0, 32.0, "EVER TEST", 2)
    assert read.stats["ignored_other_sentences"] == 1


def test_nmea_class_b_static_type24_and_type19(tmp_path):
    a = pyais.encode_dict({"type": 24, "mmsi": 338000001, "partno": 0, "shipname": "SMALL ONE"})[0]
    b = pyais.encode_dict({"type": 24, "mmsi": 338000001, "partno": 1, "to_bow": 8, "to_stern": 4,
                           "to_port": 2, "to_starboard": 2})[0]
    [t19] = pyais.encode_dict({"type": 19, "mmsi": 338000002, "lat": 9.0, "lon": -79.49, "speed": 5.0,
                               "course": 90.0, "heading": 90, "shipname": "NINETEEN", "to_bow": 20, "to_stern": 5,
                               "to_port": 3, "to_starboard": 3})
    lines = [a, b]
    lines += [position(338000001, T0 + t, 9.0 + 1e-5 * t, -79.5, msg_type=18) for t in (0, 10, 20)]
    lines += [tagged(t19, T0), position(338000002, T0 + 20, 9.0, -79.4895, msg_type=18)]
    path = tmp_path / "b.txt"
    path.write_text("\n".join(lines) + "\n")
    assert ais.detect_format(path) == "nmea"
    res = ais.import_ais([path])
    ships = {t.mmsi: t for t in res.tracks}
    assert (ships[338000001].length, ships[338000001].beam, ships[338000001].vessel_name) == (12.0, 4.0, "SMALL ONE")
    assert (ships[338000002].length, ships[338000002].beam, ships[338000002].vessel_name) == (25.0, 6.0, "NINETEEN")
    assert ships[338000002].course_yaw[0] == pytest.approx(0.0)  # type 19 COG 90 -> east
    assert res.issues == []


# ------------------------------------------------------------------ scenario file and command


def test_written_scenario_loads_and_matches_the_projected_fixes(tmp_path):
    rows = [row(372000000, T0 + t, 9.0 + 2e-5 * t, -79.5 + 1e-5 * t, cog=26.6) for t in range(0, 70, 10)]
    path = write_csv(tmp_path / "a.csv", rows)
    res = ais.import_ais([path], origin=(9.0, -79.5))
    out = ais.write_scenario(res, tmp_path / "imported.yaml")
    sc = load_scenario(out)
    [ship] = sc.target_ships
    assert (ship.name, ship.length, ship.beam) == ("mmsi_372000000", 200.0, 32.0)
    # the fix at t = 30 s lies on the grid: the scenario ship is there at t = 30
    pos, _, _ = ship.state(np.array(30.0))
    np.testing.assert_allclose(pos, ais.project_enu(9.0 + 6e-4, -79.5 + 3e-4, 9.0, -79.5), atol=1e-3)
    doc = yaml.safe_load(out.read_text())["/**"]["ros__parameters"]["scenario"]
    assert doc["target_ships"]["mmsi_372000000"]["mmsi"] == 372000000
    assert doc["ais"]["origin_lat"] == 9.0 and doc["geo_origin"] == [9.0, -79.5]
    assert "set them" in sc.description  # the placeholder leader is flagged


def test_template_keeps_everything_but_the_ships(tmp_path):
    template = tmp_path / "tmpl.yaml"
    template.write_text(
        "/**:\n  ros__parameters:\n    scenario:\n      name: tmpl\n      kind: scripted\n"
        "      duration: 300.0\n      geo_origin: [9.0, -79.5]\n      start_clock: '2024-03-02T19:16:00Z'\n"
        "      leader: {start: [0.0, 0.0, 0.0], goal: [320.0, 0.0]}\n"
        "      formation: {layout: hexagon, n_followers: 6, spacing: 20.0}\n"
        "      obstacles: {circles: [100.0, 50.0, 5.0]}\n"
        "      target_ships:\n        old: {length: 20.0, beam: 6.0, speed: 2.0, waypoints: [0.0, 0.0, 10.0, 0.0]}\n")
    path = write_csv(tmp_path / "a.csv", [row(372000000, T0 + t, 9.001, -79.5 + 1e-5 * t) for t in (0, 10, 20)])
    out = tmp_path / "out.yaml"
    assert main(["ais-import", str(path), "--out", str(out), "--template", str(template)]) == 0
    sc = load_scenario(out)
    assert sc.name == "tmpl" and sc.duration == 300.0 and sc.n_followers == 6
    np.testing.assert_allclose(sc.circles, [[100.0, 50.0, 5.0]])
    assert [s.name for s in sc.target_ships] == ["mmsi_372000000"]
    # the template's geo_origin is the frame: 0.001 deg north of it = 110.6 m
    assert sc.target_ships[0].xy[0, 1] == pytest.approx(110.6, abs=0.1)
    assert main(["ais-import", str(path), "--out", str(out), "--template", str(template), "--origin", "8,-79"]) == 2
    assert main(["ais-import", str(path), "--out", str(template), "--template", str(template)]) == 2


def test_template_shipped_scenario(tmp_path):
    path = write_csv(tmp_path / "a.csv", [row(372000000, T0 + t, 9.0, -79.5 + 1e-5 * t) for t in (0, 10, 20)])
    out = tmp_path / "six.yaml"
    assert main(["ais-import", str(path), "--out", str(out), "--template", "six_dynamic"]) == 0  # a shipped name
    sc = load_scenario(out)
    assert sc.name == "six_dynamic" and [s.name for s in sc.target_ships] == ["mmsi_372000000"]
    np.testing.assert_allclose(sc.leader_goal, [320.0, 0.0])


def test_cli_end_to_end_with_report(tmp_path, capsys):
    csv_path = write_csv(tmp_path / "a.csv", [row(372000000, T0 + t, 9.0, -79.5 + 1e-5 * t) for t in range(0, 60, 10)]
                         + ["broken,line"])
    nmea = tmp_path / "b.nmea"
    nmea.write_text("\n".join([*static5(352000001),
                               *(position(352000001, T0 + t, 9.001, -79.5 + 1e-5 * t) for t in range(0, 60, 10)),
                               "!AIVDM,1,1,,A,zzz,0*00"]) + "\n")
    out, report = tmp_path / "scen" / "ais.yaml", tmp_path / "report.json"
    rc = main(["ais-import", str(csv_path), str(nmea), "--out", str(out), "--resample", "5", "--max-gap", "60",
               "--start", "2024-03-02T19:16:00", "--end", "2024-03-02T19:17:00", "--report", str(report)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "2 ship(s) as 2 track(s)" in text
    assert f"{csv_path}:8: expected 17 fields" in text and f"{nmea}:9: bad checksum" in text
    sc = load_scenario(out)
    assert sorted(s.name for s in sc.target_ships) == ["mmsi_352000001", "mmsi_372000000"]
    assert all(np.allclose(np.diff(s.times), 5.0) for s in sc.target_ships)
    rep = json.loads(report.read_text())
    assert [(i["line"], i["source"]) for i in rep["issues"]] == [(8, str(csv_path)), (9, str(nmea))]
    assert rep["counts"]["ships"] == 2 and rep["settings"]["window_start_utc"] == "2024-03-02T19:16:00Z"


@pytest.mark.parametrize("extra, needle", [
    (["--bbox", "9,-80,10"], "--bbox '9,-80,10': must be LAT_MIN,LON_MIN,LAT_MAX,LON_MAX"),
    (["--origin", "95,0"], "origin (--origin) 95.0,0.0: latitude 95 outside"),
    (["--resample", "-1"], "resample_s (--resample) must be >= 0"),
    (["--max-gap", "0"], "max_gap_s (--max-gap) must be a number of seconds > 0"),
    (["--mmsi", "12x"], "--mmsi '12x': an MMSI is an integer"),
    (["--start", "noon"], "--start 'noon' is not an ISO 8601"),
    (["--default-size", "0,5"], "default_size (--default-size) must be LENGTH,BEAM"),
    (["--bbox", "10,-80,11,-79"], "nothing usable"),
])
def test_cli_bad_values_exit_2_naming_the_parameter(tmp_path, capsys, extra, needle):
    path = write_csv(tmp_path / "a.csv", [row(372000000, T0 + t, 9.0, -79.5 + 1e-5 * t) for t in (0, 10, 20)])
    out = tmp_path / "o.yaml"
    assert main(["ais-import", str(path), "--out", str(out), *extra]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_cli_missing_input_and_unknown_format(tmp_path, capsys):
    assert main(["ais-import", str(tmp_path / "none.csv"), "--out", str(tmp_path / "o.yaml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    odd = tmp_path / "odd.dat"
    odd.write_text("hello world\n")
    assert main(["ais-import", str(odd), "--out", str(tmp_path / "o.yaml")]) == 2
    assert "cannot tell the format" in capsys.readouterr().err
