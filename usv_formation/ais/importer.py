"""AIS data -> target-ship tracks in the scenario's ENU frame (``usv-formation ais-import``).

Two input formats:

- CSV in the US MarineCadastre layout: a header row naming at least ``MMSI, BaseDateTime,
  LAT, LON`` (any order, any case); ``SOG, COG, Heading, Length, Width, VesselName`` are used
  when present, other columns are ignored. ``BaseDateTime`` is ISO 8601
  (``2024-03-02T19:16:00``); without a zone it is taken as UTC, as MarineCadastre writes it.
- Raw NMEA 0183 ``!AIVDM`` / ``!AIVDO`` sentences, decoded with pyais, multi-sentence
  messages assembled. A position needs a receive time, taken from (first match wins) a tag
  block's ``c:`` field (unix seconds; values above 1e11 are read as milliseconds), a leading
  timestamp before the sentence (``2024-03-02T19:16:00Z !AIVDM...`` or
  ``1709406960 !AIVDM...``, separated by blanks, a comma or a semicolon) or a trailing one
  after the checksum (``!AIVDM...*5C,1709406960``). The AIS "second" field is not a time
  (it holds only the second of the minute), so a position without one of these is reported
  and skipped, never given a made-up time. Static data (types 5, 19, 24) needs no time.

Every problem is an :class:`AisIssue` (source file, 1-based line number, message), and the
line it concerns is skipped: unparseable lines, bad checksums, positions out of range or
"not available" (lat 91, lon 181), fragments without their partners, positions without a
time, conflicting duplicates, position jumps, ships without a length and beam (left out;
no size is invented unless the caller passes an explicit default size, which is then
marked on the ship). The "not available" codes of the optional fields (SOG 102.3, COG 360,
heading 511) are the standard way of sending no value: the field is left empty and the
position kept, counted in the statistics rather than reported line by line. An optional
field that is present but impossible (COG 400) is reported and left empty.

Frame: positions are projected onto the local tangent plane (ENU) of the WGS-84 ellipsoid at
an origin: geodetic -> ECEF -> rotation into east/north/up at the origin, and the up
component dropped. Within ``d`` of the origin the horizontal distances are shortened by
about ``d**3 / (6 R**2)`` (0.5 mm at 5 km, 3 cm at 20 km, R ~ 6371 km), far below what an AIS
fix resolves. Courses and headings (degrees clockwise from north) become ENU yaw (radians
counter-clockwise from east, in [-pi, pi)) once, here, by :func:`course_to_yaw`.

Tracks: per ship, sorted by time, duplicate times dropped, implausible jumps dropped, split
where two fixes are more than ``max_gap_s`` apart (a gap is never bridged by interpolation:
each piece becomes its own ship, ``mmsi_<MMSI>_part<k>``), then resampled by linear
interpolation in ENU onto the grid ``window_start + k * resample_s``. Times are seconds from
the window start.

This module imports neither rclpy nor torch.
"""

from __future__ import annotations

import csv
import math
import re
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import yaml

# WGS-84 ellipsoid (NIMA TR8350.2): semi-major axis and flattening.
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

KNOT = 1852.0 / 3600.0  # m/s

# AIS "not available" codes (ITU-R M.1371): lat 91, lon 181, SOG 102.3 kn, COG 360, heading 511.
LAT_NOT_AVAILABLE = 91.0
LON_NOT_AVAILABLE = 181.0
SOG_NOT_AVAILABLE = 102.3
COG_NOT_AVAILABLE = 360.0
HEADING_NOT_AVAILABLE = 511
# Largest sizes the AIS dimension fields can carry (9 + 9 bits bow/stern, 6 + 6 bits port/starboard).
MAX_AIS_LENGTH = 511.0 + 511.0
MAX_AIS_BEAM = 63.0 + 63.0

POSITION_TYPES = (1, 2, 3, 18, 19)
STATIC_TYPES = (5, 19, 24)

CSV_REQUIRED = ("MMSI", "BASEDATETIME", "LAT", "LON")
CSV_OPTIONAL = ("SOG", "COG", "HEADING", "LENGTH", "WIDTH", "VESSELNAME")

PROJECTION = ("local tangent plane (ENU) of the WGS-84 ellipsoid at the origin, up component dropped; "
              "horizontal distances shortened by about d^3/(6 R^2): 0.5 mm at 5 km, 3 cm at 20 km")


# --------------------------------------------------------------------------- records


@dataclass(frozen=True)
class AisIssue:
    """A problem in the input: ``source`` file, 1-based ``line``, what was wrong and what was done."""

    line: int
    message: str
    source: str = ""

    def __str__(self) -> str:
        return f"{self.source}:{self.line}: {self.message}"


@dataclass(frozen=True)
class AisPosition:
    """One position fix. ``time`` is unix seconds (UTC). Yaws are ENU (rad), None if not sent."""

    mmsi: int
    time: float
    lat: float
    lon: float
    sog_mps: float | None
    course_yaw: float | None
    heading_yaw: float | None
    source: str
    line: int


@dataclass(frozen=True)
class AisStatic:
    """Static data of a ship: hull length and beam (m, None when not sent) and name."""

    mmsi: int
    length: float | None
    beam: float | None
    name: str
    source: str
    line: int


@dataclass
class AisRead:
    """What the readers return: positions and static reports that passed, issues, counts."""

    positions: list[AisPosition] = field(default_factory=list)
    statics: list[AisStatic] = field(default_factory=list)
    issues: list[AisIssue] = field(default_factory=list)
    stats: Counter = field(default_factory=Counter)

    def extend(self, other: "AisRead") -> None:
        self.positions.extend(other.positions)
        self.statics.extend(other.statics)
        self.issues.extend(other.issues)
        self.stats.update(other.stats)


@dataclass(frozen=True)
class AisFilter:
    """Which records to keep: time window (unix s, inclusive), lat/lon box, MMSIs (None: all)."""

    start: float | None = None
    end: float | None = None
    bbox: tuple[float, float, float, float] | None = None  # lat_min, lon_min, lat_max, lon_max
    mmsi: frozenset[int] | None = None

    def __post_init__(self):
        if self.start is not None and self.end is not None and not self.start < self.end:
            raise ValueError(f"the time window is empty: start {format_utc(self.start)} is not before "
                             f"end {format_utc(self.end)}")
        if self.bbox is not None:
            check_bbox(self.bbox)

    def keeps_ship(self, mmsi: int) -> bool:
        return self.mmsi is None or mmsi in self.mmsi

    def keeps_time(self, t: float) -> bool:
        return (self.start is None or t >= self.start) and (self.end is None or t <= self.end)

    def keeps_area(self, lat: float, lon: float) -> bool:
        if self.bbox is None:
            return True
        la0, lo0, la1, lo1 = self.bbox
        return la0 <= lat <= la1 and lo0 <= lon <= lo1


@dataclass(frozen=True)
class AisTrack:
    """A target ship's resampled track piece. ``times`` (s from the window start), ``xy`` (m, ENU),
    ``course_yaw`` (rad, ENU, NaN where the fixes around a sample carried no COG)."""

    name: str
    mmsi: int
    vessel_name: str
    length: float
    beam: float
    size_from: str  # "ais" or "default-size"
    times: np.ndarray
    xy: np.ndarray
    course_yaw: np.ndarray
    source: str
    first_line: int


@dataclass
class AisImport:
    """The result of :func:`import_ais`: tracks, every issue, counts and the settings used."""

    tracks: list[AisTrack]
    issues: list[AisIssue]
    stats: Counter
    settings: dict[str, Any]


# --------------------------------------------------------------------------- conversions


def course_to_yaw(course_deg):
    """Compass course or heading (degrees clockwise from north) -> ENU yaw (radians
    counter-clockwise from east), wrapped into [-pi, pi). Works on scalars and arrays."""
    yaw = np.pi / 2.0 - np.radians(course_deg)
    wrapped = (yaw + np.pi) % (2.0 * np.pi) - np.pi
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def _ecef(lat_deg, lon_deg):
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)  # prime-vertical radius
    return (n * np.cos(lat) * np.cos(lon), n * np.cos(lat) * np.sin(lon), n * (1.0 - WGS84_E2) * np.sin(lat))


def project_enu(lat_deg, lon_deg, origin_lat: float, origin_lon: float) -> np.ndarray:
    """WGS-84 lat/lon (deg, on the ellipsoid) -> east, north (m) on the local tangent plane at the
    origin. Returns an array shaped ``(..., 2)``."""
    x, y, z = _ecef(np.asarray(lat_deg, float), np.asarray(lon_deg, float))
    x0, y0, z0 = _ecef(origin_lat, origin_lon)
    dx, dy, dz = x - x0, y - y0, z - z0
    p, l = math.radians(origin_lat), math.radians(origin_lon)
    east = -math.sin(l) * dx + math.cos(l) * dy
    north = -math.sin(p) * math.cos(l) * dx - math.sin(p) * math.sin(l) * dy + math.cos(p) * dz
    return np.stack([east, north], axis=-1)


def parse_utc(text: str, what: str = "time") -> float:
    """ISO 8601 date-time -> unix seconds. Without a zone it is UTC (as AIS data is)."""
    try:
        dt = datetime.fromisoformat(text.strip())
    except ValueError:
        raise ValueError(f"{what} {text!r} is not an ISO 8601 date-time (e.g. 2024-03-02T19:16:00)") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.timestamp()


def format_utc(t: float) -> str:
    return datetime.fromtimestamp(t, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def check_bbox(bbox: Sequence[float]) -> tuple[float, float, float, float]:
    if len(bbox) != 4:
        raise ValueError(f"bbox must be LAT_MIN,LON_MIN,LAT_MAX,LON_MAX (4 numbers), got {list(bbox)}")
    la0, lo0, la1, lo1 = (float(v) for v in bbox)
    if not (-90.0 <= la0 < la1 <= 90.0):
        raise ValueError(f"bbox latitudes must satisfy -90 <= LAT_MIN < LAT_MAX <= 90, got {la0}, {la1}")
    if not (-180.0 <= lo0 < lo1 <= 180.0):
        # a box across the antimeridian (lon_min > lon_max) is not supported: say so rather than guess
        raise ValueError(f"bbox longitudes must satisfy -180 <= LON_MIN < LON_MAX <= 180 (boxes across the "
                         f"antimeridian are not supported), got {lo0}, {lo1}")
    return la0, lo0, la1, lo1


def _position_problem(lat: float, lon: float) -> str | None:
    """Why a lat/lon pair is unusable, or None."""
    if not (math.isfinite(lat) and math.isfinite(lon)):
        return f"position lat {lat}, lon {lon} is not a number"
    if lat == LAT_NOT_AVAILABLE or lon == LON_NOT_AVAILABLE:
        return f"position not available (lat {lat:g}, lon {lon:g}; AIS sends 91/181 for no position)"
    if not -90.0 <= lat <= 90.0:
        return f"latitude {lat:g} outside [-90, 90]"
    if not -180.0 <= lon <= 180.0:
        return f"longitude {lon:g} outside [-180, 180]"
    return None


class _Optional:
    """Turns the optional fields (SOG, COG, heading) into SI / ENU values or None, reporting
    impossible values and counting the "not available" codes."""

    def __init__(self, out: AisRead, source: str):
        self.out, self.source = out, source

    def _note(self, line: int, message: str) -> None:
        self.out.issues.append(AisIssue(line, message, self.source))

    def sog(self, value: float | None, line: int) -> float | None:
        if value is None:
            return None
        if abs(value - SOG_NOT_AVAILABLE) < 1e-6:
            self.out.stats["sog_not_available"] += 1
            return None
        if not (math.isfinite(value) and 0.0 <= value < SOG_NOT_AVAILABLE):
            self._note(line, f"SOG {value:g} kn outside [0, 102.2]: speed left empty, position kept")
            return None
        return value * KNOT

    def course(self, value: float | None, line: int) -> float | None:
        if value is None:
            return None
        if abs(value - COG_NOT_AVAILABLE) < 1e-6:
            self.out.stats["cog_not_available"] += 1
            return None
        if not (math.isfinite(value) and 0.0 <= value < 360.0):
            self._note(line, f"COG {value:g} deg outside [0, 360): course left empty, position kept")
            return None
        return course_to_yaw(value)

    def heading(self, value: float | None, line: int) -> float | None:
        if value is None:
            return None
        if value == HEADING_NOT_AVAILABLE:
            self.out.stats["heading_not_available"] += 1
            return None
        if not (math.isfinite(value) and 0.0 <= value < 360.0):
            self._note(line, f"heading {value:g} deg outside [0, 360) and not 511: heading left empty, position kept")
            return None
        return course_to_yaw(value)


def _valid_mmsi(value: int) -> bool:
    return 0 < value <= 999_999_999


# --------------------------------------------------------------------------- CSV


def _csv_number(text: str) -> float | None:
    text = text.strip()
    if text == "":
        return None
    return float(text)  # raises ValueError for text that is not a number


def read_ais_csv(path: str | Path, keep: AisFilter | None = None) -> AisRead:
    """Read a MarineCadastre-style AIS CSV. Malformed rows are reported and skipped."""
    path = Path(path)
    keep = keep or AisFilter()
    src = str(path)
    out = AisRead()
    opt = _Optional(out, src)
    columns: dict[str, int] | None = None
    with open(path, "r", encoding="utf-8-sig", errors="replace", newline="") as fh:
        for line_no, text in enumerate(fh, start=1):
            if not text.strip():
                continue
            # one physical line at a time, so that every issue names its exact line
            row = next(csv.reader([text]))
            if columns is None:
                columns = {name.strip().upper(): i for i, name in enumerate(row)}
                missing = [c for c in CSV_REQUIRED if c not in columns]
                if missing:
                    raise ValueError(f"{src}:{line_no}: the CSV header lacks the column(s) {missing}; "
                                     f"an AIS CSV needs {list(CSV_REQUIRED)} (MarineCadastre layout), got {row}")
                n_fields = len(row)
                continue
            out.stats["csv_rows"] += 1
            if len(row) != n_fields:
                out.issues.append(AisIssue(line_no, f"expected {n_fields} fields as in the header, got {len(row)}; "
                                                    "row skipped", src))
                continue

            def cell(name: str) -> str:
                i = columns.get(name)
                return row[i].strip() if i is not None else ""

            try:
                mmsi = int(cell("MMSI"))
            except ValueError:
                out.issues.append(AisIssue(line_no, f"MMSI {cell('MMSI')!r} is not an integer; row skipped", src))
                continue
            if not _valid_mmsi(mmsi):
                out.issues.append(AisIssue(line_no, f"MMSI {mmsi} outside 1..999999999; row skipped", src))
                continue
            if not keep.keeps_ship(mmsi):
                out.stats["filtered_mmsi"] += 1
                continue
            try:
                t = parse_utc(cell("BASEDATETIME"), "BaseDateTime")
            except ValueError as exc:
                out.issues.append(AisIssue(line_no, f"{exc}; row skipped", src))
                continue
            if not keep.keeps_time(t):
                out.stats["filtered_time"] += 1
                continue
            try:
                lat, lon = float(cell("LAT")), float(cell("LON"))
            except ValueError:
                out.issues.append(AisIssue(line_no, f"LAT {cell('LAT')!r} / LON {cell('LON')!r} not numbers; row skipped", src))
                continue
            problem = _position_problem(lat, lon)
            if problem:
                out.issues.append(AisIssue(line_no, problem + "; row skipped", src))
                continue
            if not keep.keeps_area(lat, lon):
                out.stats["filtered_area"] += 1
                continue
            values: dict[str, float | None] = {}
            bad = None
            for name in ("SOG", "COG", "HEADING", "LENGTH", "WIDTH"):
                try:
                    values[name] = _csv_number(cell(name))
                except ValueError:
                    bad = f"{name} {cell(name)!r} is not a number; row skipped"
                    break
            if bad:
                out.issues.append(AisIssue(line_no, bad, src))
                continue
            out.positions.append(AisPosition(
                mmsi, t, lat, lon, opt.sog(values["SOG"], line_no), opt.course(values["COG"], line_no),
                opt.heading(values["HEADING"], line_no), src, line_no))
            length, beam = values["LENGTH"], values["WIDTH"]
            length = _size_or_none(length, MAX_AIS_LENGTH, "Length", line_no, out, src)
            beam = _size_or_none(beam, MAX_AIS_BEAM, "Width", line_no, out, src)
            out.statics.append(AisStatic(mmsi, length, beam, cell("VESSELNAME"), src, line_no))
    if columns is None:
        raise ValueError(f"{src}: the file is empty (no CSV header)")
    return out


def _size_or_none(value: float | None, upper: float, what: str, line: int, out: AisRead, src: str) -> float | None:
    # 0 (or empty) is how AIS says "not sent"; it is no size, and no size is invented
    if value is None or value == 0.0:
        return None
    if not (math.isfinite(value) and 0.0 < value <= upper):
        out.issues.append(AisIssue(line, f"{what} {value:g} m outside (0, {upper:g}]: size ignored", src))
        return None
    return float(value)


# --------------------------------------------------------------------------- NMEA

_SENTENCE = re.compile(r"^(?P<sentence>\\.*?\\[!$].*?\*[0-9A-Fa-f]{2}|[!$].*?\*[0-9A-Fa-f]{2})(?P<rest>.*)$")
_OTHER_NMEA = re.compile(r"^[!$][A-Z0-9]{5},[^*]*\*([0-9A-Fa-f]{2})$")


def _time_token(text: str) -> float:
    """A unix time (seconds, or milliseconds above 1e11) or ISO 8601 date-time -> unix seconds."""
    text = text.strip()
    try:
        value = float(text)
    except ValueError:
        return parse_utc(text, "timestamp")
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"timestamp {text!r} is not a unix time")
    return value / 1000.0 if value > 1e11 else value


def _nmea_checksum(body: str) -> int:
    value = 0
    for ch in body.encode("ascii", errors="replace"):
        value ^= ch
    return value


def read_ais_nmea(path: str | Path, keep: AisFilter | None = None) -> AisRead:
    """Read raw NMEA AIVDM/AIVDO sentences (see the module docstring for where times come from)."""
    from pyais.exceptions import AISBaseException, UnknownMessageException
    from pyais.messages import AISSentence, NMEASentenceFactory

    path = Path(path)
    keep = keep or AisFilter()
    src = str(path)
    out = AisRead()
    opt = _Optional(out, src)
    # fragments waiting for their partners, keyed by (talker+type, sequence id, channel)
    pending: dict[tuple, list[tuple[int, Any, float | None]]] = {}

    def issue(line: int, message: str) -> None:
        out.issues.append(AisIssue(line, message, src))

    def incomplete(frags) -> None:
        got = ", ".join(str(f[1].frag_num) for f in frags)
        issue(frags[0][0], f"multi-sentence message incomplete: got fragment(s) {got} of {frags[0][1].frag_cnt}; skipped")

    with open(path, "r", encoding="ascii", errors="replace") as fh:
        for line_no, text in enumerate(fh, start=1):
            text = text.strip()
            if not text or text.startswith("#"):
                continue
            out.stats["nmea_lines"] += 1
            start = min((i for i in (text.find("!"), text.find("\\"), text.find("$")) if i >= 0), default=-1)
            if start < 0:
                issue(line_no, "not an NMEA sentence (no '!', '$' or tag block); skipped")
                continue
            time_ = None
            prefix = text[:start].strip().rstrip(",;").strip()
            if prefix:
                try:
                    time_ = _time_token(prefix)
                except ValueError as exc:
                    issue(line_no, f"cannot read the text before the sentence as a time: {exc}; skipped")
                    continue
            m = _SENTENCE.match(text[start:])
            if not m:
                issue(line_no, "unparseable NMEA sentence (no '*hh' checksum); skipped")
                continue
            sentence_text, rest = m.group("sentence"), m.group("rest").strip().lstrip(",;").strip()
            if rest:
                try:
                    trailing = _time_token(rest)
                except ValueError as exc:
                    issue(line_no, f"cannot read the text after the checksum as a time: {exc}; skipped")
                    continue
                time_ = trailing if time_ is None else time_
            try:
                sentence = NMEASentenceFactory.produce(sentence_text.encode("ascii"))
            except UnknownMessageException:
                bare = sentence_text.split("\\")[-1]
                other = _OTHER_NMEA.match(bare)
                if other and int(other.group(1), 16) == _nmea_checksum(bare[1:bare.rindex("*")]):
                    out.stats["ignored_other_sentences"] += 1  # a valid NMEA sentence, just not AIS
                else:
                    issue(line_no, f"unparseable NMEA sentence {bare[:40]!r}; skipped")
                continue
            except (AISBaseException, ValueError, IndexError, UnicodeError) as exc:
                issue(line_no, f"unparseable NMEA sentence: {exc}; skipped")
                continue
            if not isinstance(sentence, AISSentence):
                out.stats["ignored_other_sentences"] += 1
                continue
            if not sentence.is_valid:
                body = sentence.raw.decode("ascii")
                issue(line_no, f"bad checksum: sentence says *{sentence.checksum:02X}, its content gives "
                               f"*{_nmea_checksum(body[1:body.rindex('*')]):02X}; skipped")
                continue
            tag = sentence.tag_block
            if tag is not None:
                tag.init()
                if not tag.is_valid:
                    issue(line_no, "bad tag block checksum; skipped")
                    continue
                if tag.receiver_timestamp is not None:
                    try:
                        time_ = _time_token(tag.receiver_timestamp)
                    except ValueError as exc:
                        issue(line_no, f"tag block c: {exc}; skipped")
                        continue

            if sentence.frag_cnt == 1:
                _decode_one(sentence, line_no, time_, out, opt, keep, issue)
                continue
            key = (sentence.talker_id + sentence.type, sentence.seq_id, sentence.channel)
            frags = pending.get(key)
            if sentence.frag_num == 1:
                if frags:
                    incomplete(frags)
                pending[key] = [(line_no, sentence, time_)]
            elif not frags or frags[-1][1].frag_num != sentence.frag_num - 1 or frags[0][1].frag_cnt != sentence.frag_cnt:
                if frags:
                    incomplete(pending.pop(key))
                issue(line_no, f"fragment {sentence.frag_num} of {sentence.frag_cnt} without the fragment(s) "
                               "before it; skipped")
                continue
            else:
                frags.append((line_no, sentence, time_))
            frags = pending[key]
            if len(frags) == sentence.frag_cnt:
                del pending[key]
                first_line = frags[0][0]
                frag_time = next((f[2] for f in frags if f[2] is not None), None)
                whole = AISSentence.assemble_from_iterable([f[1] for f in frags])
                _decode_one(whole, first_line, frag_time, out, opt, keep, issue)
    for frags in pending.values():
        incomplete(frags)
    return out


def _decode_one(sentence, line: int, time_: float | None, out: AisRead, opt: _Optional, keep: AisFilter, issue) -> None:
    from pyais.exceptions import AISBaseException

    try:
        msg = sentence.decode()
    except (AISBaseException, ValueError, IndexError, KeyError) as exc:
        issue(line, f"cannot decode the AIS payload: {type(exc).__name__} {exc}; skipped")
        return
    mtype = int(msg.msg_type)
    if mtype not in POSITION_TYPES and mtype not in STATIC_TYPES:
        out.stats[f"ignored_message_type_{mtype}"] += 1
        return
    mmsi = getattr(msg, "mmsi", None)
    if mmsi is None or not _valid_mmsi(int(mmsi)):
        issue(line, f"message type {mtype}: MMSI {mmsi} outside 1..999999999; skipped")
        return
    mmsi = int(mmsi)
    if not keep.keeps_ship(mmsi):
        out.stats["filtered_mmsi"] += 1
        return
    src = opt.source
    if mtype in STATIC_TYPES:
        length = beam = None
        dims = [getattr(msg, k, None) for k in ("to_bow", "to_stern", "to_port", "to_starboard")]
        if all(d is not None for d in dims):
            # each side 0 means "not sent"; a size needs both ends of both axes
            length = float(dims[0] + dims[1]) if dims[0] and dims[1] else None
            beam = float(dims[2] + dims[3]) if dims[2] and dims[3] else None
        name = (getattr(msg, "shipname", None) or "").strip().rstrip("@").strip()
        out.statics.append(AisStatic(mmsi, length, beam, name, src, line))
    if mtype in POSITION_TYPES:
        if time_ is None:
            issue(line, f"position report (type {mtype}) without a time (no tag block c:, no timestamp before or "
                        "after the sentence); skipped")
            return
        if not keep.keeps_time(time_):
            out.stats["filtered_time"] += 1
            return
        lat, lon = msg.lat, msg.lon
        if lat is None or lon is None:
            issue(line, f"position report (type {mtype}) truncated: no lat/lon; skipped")
            return
        problem = _position_problem(float(lat), float(lon))
        if problem:
            issue(line, problem + "; skipped")
            return
        if not keep.keeps_area(lat, lon):
            out.stats["filtered_area"] += 1
            return
        out.positions.append(AisPosition(
            mmsi, float(time_), float(lat), float(lon), opt.sog(_float(msg.speed), line),
            opt.course(_float(msg.course), line), opt.heading(_float(msg.heading), line), src, line))


def _float(v) -> float | None:
    return None if v is None else float(v)


# --------------------------------------------------------------------------- reading


def detect_format(path: str | Path) -> str:
    """'csv' or 'nmea', from the first non-blank line."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"AIS input {str(path)!r} does not exist")
    with open(path, "r", encoding="utf-8-sig", errors="replace") as fh:
        for text in fh:
            if text.strip() and not text.startswith("#"):
                upper = text.upper()
                if "MMSI" in upper and "BASEDATETIME" in upper:
                    return "csv"
                if "VDM" in upper or "VDO" in upper or text.lstrip()[:1] in "!\\":
                    return "nmea"
                break
    raise ValueError(f"cannot tell the format of {str(path)!r}: its first line is neither a MarineCadastre CSV "
                     "header (MMSI, BaseDateTime, ...) nor an AIVDM/AIVDO sentence; pass --format csv or nmea")


def read_ais(paths: Iterable[str | Path], fmt: str = "auto", keep: AisFilter | None = None) -> AisRead:
    if fmt not in ("auto", "csv", "nmea"):
        raise ValueError(f"format {fmt!r} is unknown; allowed: auto, csv, nmea")
    total = AisRead()
    for p in paths:
        if not Path(p).is_file():
            raise FileNotFoundError(f"AIS input {str(p)!r} does not exist")
        kind = detect_format(p) if fmt == "auto" else fmt
        total.extend(read_ais_csv(p, keep) if kind == "csv" else read_ais_nmea(p, keep))
    return total


# --------------------------------------------------------------------------- ships and tracks


def _ship_static(statics: list[AisStatic], issues: list[AisIssue]) -> tuple[float | None, float | None, str]:
    """Size and name of one ship from all its static reports: the most frequent full size
    (ties: the first seen); a conflicting size is reported once."""
    sizes = [(s.length, s.beam) for s in statics if s.length is not None and s.beam is not None]
    names = [s.name for s in statics if s.name]
    name = Counter(names).most_common(1)[0][0] if names else ""
    if not sizes:
        return None, None, name
    counts = Counter(sizes)
    size = max(counts, key=lambda k: (counts[k], -sizes.index(k)))
    other = next((s for s in statics if s.length is not None and s.beam is not None and (s.length, s.beam) != size), None)
    if other is not None:
        issues.append(AisIssue(other.line, f"MMSI {other.mmsi} reports {other.length:g} x {other.beam:g} m here but "
                                           f"{size[0]:g} x {size[1]:g} m in most reports; using the latter", other.source))
    return size[0], size[1], name


def default_origin(positions: Sequence[AisPosition], bbox=None) -> tuple[float, float]:
    """The centre of the --bbox when given, else the median lat/lon of the positions (a median,
    so that a few stray fixes far away do not move the origin)."""
    if bbox is not None:
        la0, lo0, la1, lo1 = bbox
        return (0.5 * (la0 + la1), 0.5 * (lo0 + lo1))
    lat = np.median([p.lat for p in positions])
    lon = np.median([p.lon for p in positions])
    return float(lat), float(lon)


def import_ais(
    paths: Sequence[str | Path],
    *,
    fmt: str = "auto",
    keep: AisFilter | None = None,
    origin: tuple[float, float] | None = None,
    resample_s: float = 10.0,
    max_gap_s: float = 120.0,
    max_speed_kn: float = 50.0,
    default_size: tuple[float, float] | None = None,
) -> AisImport:
    """Read, filter, project, split and resample. Raises ValueError when no ship remains."""
    keep = keep or AisFilter()
    if not (math.isfinite(resample_s) and resample_s >= 0):
        raise ValueError(f"resample_s (--resample) must be >= 0 s (0: keep the AIS fixes' own times), got {resample_s}")
    if not (math.isfinite(max_gap_s) and max_gap_s > 0):
        raise ValueError(f"max_gap_s (--max-gap) must be a number of seconds > 0, got {max_gap_s}")
    if resample_s > 0 and max_gap_s < resample_s:
        raise ValueError(f"max_gap_s (--max-gap) {max_gap_s:g} s must be at least the resample step (--resample) {resample_s:g} s, "
                         "or every piece would be shorter than one step")
    if not (math.isfinite(max_speed_kn) and max_speed_kn >= 0):
        raise ValueError(f"max_speed_kn (--max-speed) must be >= 0 kn (0: no jump check), got {max_speed_kn}")
    if default_size is not None:
        L, B = default_size
        if not (0 < L <= MAX_AIS_LENGTH and 0 < B <= MAX_AIS_BEAM):
            raise ValueError(f"default_size (--default-size) must be LENGTH,BEAM with 0 < LENGTH <= {MAX_AIS_LENGTH:g} m and "
                             f"0 < BEAM <= {MAX_AIS_BEAM:g} m, got {L:g},{B:g}")
    if origin is not None and _position_problem(*origin):
        raise ValueError(f"origin (--origin) {origin[0]},{origin[1]}: {_position_problem(*origin)}; allowed: LAT in [-90, 90], LON in [-180, 180]")

    read = read_ais(paths, fmt, keep)
    issues, stats = list(read.issues), Counter(read.stats)
    if not read.positions:
        raise ValueError(_nothing_left("no position report passed the checks and filters", read, paths))
    t0 = keep.start if keep.start is not None else min(p.time for p in read.positions)
    if origin is None:
        origin = default_origin(read.positions, keep.bbox)

    statics_by_ship: dict[int, list[AisStatic]] = defaultdict(list)
    for s in read.statics:
        statics_by_ship[s.mmsi].append(s)
    by_ship: dict[int, list[AisPosition]] = defaultdict(list)
    for p in read.positions:
        by_ship[p.mmsi].append(p)

    tracks: list[AisTrack] = []
    max_speed = max_speed_kn * KNOT
    for mmsi in sorted(by_ship):
        fixes = sorted(by_ship[mmsi], key=lambda p: (p.time, p.source, p.line))
        length, beam, vessel_name = _ship_static(statics_by_ship.get(mmsi, []), issues)
        size_from = "ais"
        if length is None or beam is None:
            if default_size is None:
                issues.append(AisIssue(fixes[0].line, f"MMSI {mmsi}: no length and beam in the AIS data (static "
                                                      "report missing or 0); ship left out (--default-size L,B "
                                                      "would use a size you give)", fixes[0].source))
                stats["ships_without_size"] += 1
                continue
            length, beam = default_size
            size_from = "default-size"
            issues.append(AisIssue(fixes[0].line, f"MMSI {mmsi}: no length and beam in the AIS data; using "
                                                  f"--default-size {length:g},{beam:g} m (marked in the output)",
                                   fixes[0].source))
        xy_all = project_enu([p.lat for p in fixes], [p.lon for p in fixes], *origin)
        # 1. one fix per time: a second receiver's copy agrees to the metre and is dropped quietly
        #    (counted); a different fix at the same time is reported
        kept_idx: list[int] = [0]
        for i in range(1, len(fixes)):
            j = kept_idx[-1]
            if fixes[i].time == fixes[j].time:
                stats["duplicate_times"] += 1
                dist = float(np.hypot(*(xy_all[i] - xy_all[j])))
                if dist > 1.0:
                    p, q = fixes[i], fixes[j]
                    issues.append(AisIssue(p.line, f"MMSI {mmsi}: a second fix at {format_utc(p.time)}, {dist:.0f} m "
                                                   f"from the one at {q.source}:{q.line}; skipped", p.source))
                continue
            kept_idx.append(i)

        def speed(a: int, b: int) -> float:
            return float(np.hypot(*(xy_all[b] - xy_all[a]))) / (fixes[b].time - fixes[a].time)

        # 2. a lone stray fix (too fast to reach and to leave, while its neighbours agree) is dropped
        if max_speed > 0 and len(kept_idx) >= 3:
            spikes = {kept_idx[k] for k in range(1, len(kept_idx) - 1)
                      if speed(kept_idx[k - 1], kept_idx[k]) > max_speed
                      and speed(kept_idx[k], kept_idx[k + 1]) > max_speed
                      and speed(kept_idx[k - 1], kept_idx[k + 1]) <= max_speed}
            for i in sorted(spikes):
                p = fixes[i]
                issues.append(AisIssue(p.line, f"MMSI {mmsi}: stray fix, {speed(kept_idx[kept_idx.index(i) - 1], i) / KNOT:.0f}"
                                               f" kn from the fix before it (> --max-speed {max_speed_kn:g} kn) while "
                                               "its neighbours agree; fix skipped", p.source))
                stats["stray_fixes"] += 1
            kept_idx = [i for i in kept_idx if i not in spikes]
        # 3. split where fixes are more than max_gap_s apart, or where the ship would have to move faster
        #    than max_speed: a gap or a jump is reported, never interpolated across
        pieces: list[list[int]] = [[kept_idx[0]]]
        for a, b in zip(kept_idx[:-1], kept_idx[1:]):
            gap = fixes[b].time - fixes[a].time
            if gap > max_gap_s:
                issues.append(AisIssue(fixes[b].line, f"MMSI {mmsi}: {gap:g} s without a fix since {fixes[a].source}:"
                                                      f"{fixes[a].line} (> --max-gap {max_gap_s:g} s); track split "
                                                      "here, not bridged", fixes[b].source))
                stats["gaps"] += 1
                pieces.append([])
            elif max_speed > 0 and speed(a, b) > max_speed:
                issues.append(AisIssue(fixes[b].line, f"MMSI {mmsi}: jump of {speed(a, b) * gap:.0f} m in {gap:g} s "
                                                      f"from {fixes[a].source}:{fixes[a].line} "
                                                      f"({speed(a, b) / KNOT:.0f} kn > --max-speed {max_speed_kn:g} kn);"
                                                      " track split here, not bridged", fixes[b].source))
                stats["jumps"] += 1
                pieces.append([])
            pieces[-1].append(b)
        made = []
        for piece in pieces:
            t_raw = np.array([fixes[i].time for i in piece]) - t0
            xy_raw = xy_all[piece]
            yaw_raw = np.array([np.nan if fixes[i].course_yaw is None else fixes[i].course_yaw for i in piece])
            if resample_s > 0:
                # grid points inside the piece; a tolerance so that a fix exactly on the grid is kept
                k0 = math.ceil(t_raw[0] / resample_s - 1e-9)
                k1 = math.floor(t_raw[-1] / resample_s + 1e-9)
                times = np.arange(k0, k1 + 1) * resample_s
            else:
                times = t_raw
            first = fixes[piece[0]]
            if len(times) < 2:
                issues.append(AisIssue(first.line, f"MMSI {mmsi}: track piece of {len(piece)} fix(es) over "
                                                   f"{t_raw[-1] - t_raw[0]:g} s gives {len(times)} sample(s), "
                                                   "needs 2; piece left out", first.source))
                stats["short_pieces"] += 1
                continue
            xy = np.column_stack([np.interp(times, t_raw, xy_raw[:, 0]), np.interp(times, t_raw, xy_raw[:, 1])])
            # course: blend unit vectors (a plain blend of angles would turn the long way across +-pi);
            # NaN where either neighbouring fix had no COG
            c = np.interp(times, t_raw, np.cos(yaw_raw))
            s = np.interp(times, t_raw, np.sin(yaw_raw))
            course_yaw = np.arctan2(s, c)
            made.append((times, xy, course_yaw, first))
        for k, (times, xy, course_yaw, first) in enumerate(made, start=1):
            name = f"mmsi_{mmsi}" if len(made) == 1 else f"mmsi_{mmsi}_part{k}"
            tracks.append(AisTrack(name, mmsi, vessel_name, float(length), float(beam), size_from, times, xy,
                                   course_yaw, first.source, first.line))
    if not tracks:
        raise ValueError(_nothing_left(f"{len(by_ship)} ship(s) had positions, none a usable track", read, paths,
                                       issues))
    order = {str(Path(p)): k for k, p in enumerate(paths)}  # the inputs' order, then line by line
    issues.sort(key=lambda i: (order.get(i.source, len(order)), i.line))
    stats["ships"] = len({t.mmsi for t in tracks})
    stats["tracks"] = len(tracks)
    stats["samples"] = int(sum(len(t.times) for t in tracks))
    stats["positions_used"] = len(read.positions)
    t_end = keep.end if keep.end is not None else t0 + max(float(t.times[-1]) for t in tracks)
    reach = max(float(np.max(np.hypot(*t.xy.T))) for t in tracks)
    settings = {
        "sources": [str(p) for p in paths],
        "format": fmt,
        "window_start_utc": format_utc(t0),
        "window_end_utc": format_utc(t_end),
        "window_start_unix": float(t0),
        "start_given": keep.start is not None,
        "duration_s": float(t_end - t0),
        "bbox": list(keep.bbox) if keep.bbox else None,
        "mmsi_filter": sorted(keep.mmsi) if keep.mmsi else None,
        "origin_lat": float(origin[0]),
        "origin_lon": float(origin[1]),
        "projection": PROJECTION,
        "max_distance_from_origin_m": reach,
        "resample_s": float(resample_s),
        "max_gap_s": float(max_gap_s),
        "max_speed_kn": float(max_speed_kn),
        "default_size": list(default_size) if default_size else None,
    }
    return AisImport(tracks, issues, stats, settings)


def _nothing_left(what: str, read: AisRead, paths, issues=None) -> str:
    issues = read.issues if issues is None else issues
    filt = {k: v for k, v in read.stats.items() if k.startswith("filtered_")}
    head = "; ".join(str(i) for i in issues[:5])
    more = f" (and {len(issues) - 5} more)" if len(issues) > 5 else ""
    return (f"nothing usable in {', '.join(str(p) for p in paths)}: {what}. "
            f"{len(issues)} issue(s){': ' + head + more if issues else ''}. "
            f"Filtered out: {filt or 'none'}")


# --------------------------------------------------------------------------- scenario output


def _round(values: Iterable[float], digits: int = 3) -> list[float]:
    # millimetres / milliseconds: far finer than AIS resolves, and keeps the file readable
    return [round(float(v), digits) for v in values]


def ship_entries(tracks: Sequence[AisTrack]) -> dict[str, dict[str, Any]]:
    """``target_ships`` entries. ``mmsi``, ``vessel_name``, ``size_from`` are extra keys that
    the scenario parser does not read; every value is a scalar or a flat number list, as a ROS 2
    parameter file needs."""
    out = {}
    for t in tracks:
        entry: dict[str, Any] = {
            "length": float(t.length),
            "beam": float(t.beam),
            "times": _round(t.times),
            "waypoints": _round(t.xy.reshape(-1)),
            "mmsi": int(t.mmsi),
            "size_from": t.size_from,
        }
        if t.vessel_name:
            entry["vessel_name"] = t.vessel_name
        out[t.name] = entry
    return out


def metadata_section(result: AisImport) -> dict[str, Any]:
    """The ``scenario.ais`` section: where the ships came from. The scenario parser ignores it;
    empty values are left out (a ROS 2 parameter file cannot type an empty list or null)."""
    s = result.settings
    meta = {
        "sources": "; ".join(s["sources"]),
        "window_start_utc": s["window_start_utc"],
        "window_end_utc": s["window_end_utc"],
        "origin_lat": round(s["origin_lat"], 9),
        "origin_lon": round(s["origin_lon"], 9),
        "projection": s["projection"],
        "resample_s": s["resample_s"],
        "max_gap_s": s["max_gap_s"],
        "max_speed_kn": s["max_speed_kn"],
        "ships": int(result.stats["ships"]),
        "tracks": int(result.stats["tracks"]),
        "samples": int(result.stats["samples"]),
        "issues": len(result.issues),
    }
    if s["bbox"]:
        meta["bbox"] = [float(v) for v in s["bbox"]]
    if s["mmsi_filter"]:
        meta["mmsi_filter"] = [int(v) for v in s["mmsi_filter"]]
    if s["default_size"]:
        meta["default_size"] = [float(v) for v in s["default_size"]]
    return meta


def template_geo_origin(template: str | Path) -> tuple[float, float] | None:
    """A template's ``scenario.geo_origin`` ([lat, lon] deg of x = y = 0), or None if it has none.
    Ships imported into a template must use it, or they would sit in another frame than its
    obstacles and leader."""
    from ..core.params import load_ros_params
    from ..core.scenario import scenario_path

    sc = load_ros_params(scenario_path(template)).get("scenario")
    if not isinstance(sc, Mapping) or "geo_origin" not in sc:
        return None
    geo = sc["geo_origin"]
    ok = (isinstance(geo, (list, tuple)) and len(geo) == 2
          and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in geo))
    if not ok or _position_problem(float(geo[0]), float(geo[1])):
        raise ValueError(f"template {str(template)!r}: scenario.geo_origin must be [lat, lon] in degrees "
                         f"(lat in [-90, 90], lon in [-180, 180]), got {geo!r}")
    return float(geo[0]), float(geo[1])


def resolve_origin(origin: tuple[float, float] | None, template: str | Path | None) -> tuple[float, float] | None:
    """The origin to import with: --origin, else the template's geo_origin, else None (import_ais
    then takes the data's centre). An --origin that contradicts the template's geo_origin is refused."""
    geo = template_geo_origin(template) if template is not None else None
    if origin is not None and geo is not None and (abs(origin[0] - geo[0]) > 1e-9 or abs(origin[1] - geo[1]) > 1e-9):
        raise ValueError(f"origin (--origin) {origin[0]},{origin[1]} differs from the template's geo_origin "
                         f"{geo[0]},{geo[1]}: the ships would sit in another frame than the template's obstacles; "
                         "leave --origin out (the template's is used)")
    return origin if origin is not None else geo


def minimal_scenario(result: AisImport, name: str) -> dict[str, Any]:
    """A scripted scenario holding only the imported ships; the leader is a placeholder."""
    return {
        "name": name,
        "kind": "scripted",
        "description": (f"AIS import of {len(result.tracks)} track(s) from {'; '.join(result.settings['sources'])}. "
                        "The leader start and goal are placeholders at the origin: set them."),
        "duration": max(round(result.settings["duration_s"], 3), 1.0),
        "control_period": 0.5,
        "disturbance": "calm",
        "geo_origin": [round(result.settings["origin_lat"], 9), round(result.settings["origin_lon"], 9)],
        "start_clock": result.settings["window_start_utc"],
        "leader": {"start": [0.0, 0.0, 0.0], "goal": [200.0, 0.0], "goal_radius": 10.0, "cruise_speed": 4.0},
        "formation": {"layout": "triangle", "n_followers": 3, "spacing": 20.0},
    }


class _ScenarioDumper(yaml.SafeDumper):
    """Mappings as blocks, lists inline (``[x1, y1, x2, y2, ...]``) as the shipped scenarios write them."""


_ScenarioDumper.add_representer(
    list, lambda dumper, value: dumper.represent_sequence("tag:yaml.org,2002:seq", value, flow_style=True))


def write_scenario(result: AisImport, out: str | Path, *, template: str | Path | None = None,
                   name: str | None = None) -> Path:
    """Write the scenario YAML (``/**: ros__parameters: scenario: ...``) and check that it loads.

    With ``template`` its scenario is kept and only ``target_ships`` (and ``ais``) replaced; the
    template's comments are not carried over (the file is written from the parsed YAML)."""
    from ..core.params import load_ros_params
    from ..core.scenario import load_scenario, scenario_path

    out = Path(out)
    if out.suffix not in (".yaml", ".yml"):
        raise ValueError(f"out (--out) {str(out)!r} must be a .yaml or .yml scenario file")
    node = "/**"
    if template is not None:
        template = scenario_path(template)  # a path, or the name of a shipped scenario
        if out.resolve() == template.resolve():
            raise ValueError(f"out (--out) {str(out)!r} is the template itself; write to another file (the "
                             "template's comments would be lost)")
        load_scenario(template)  # refuse a template that is not a valid scenario to begin with
        with open(template, "r", encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
        node = next(k for k, v in doc.items() if isinstance(v, Mapping) and "ros__parameters" in v)
        params = dict(load_ros_params(template))
        scenario = dict(params["scenario"])
        geo = template_geo_origin(template)
        s = result.settings
        if geo is not None and (abs(geo[0] - s["origin_lat"]) > 1e-9 or abs(geo[1] - s["origin_lon"]) > 1e-9):
            raise ValueError(f"the ships were projected about {s['origin_lat']},{s['origin_lon']} but the template "
                             f"{str(template)!r} has geo_origin {geo[0]},{geo[1]}: import with its origin")
        if name:
            scenario["name"] = name
    else:
        params = {}
        scenario = minimal_scenario(result, name or out.stem)
    scenario["target_ships"] = ship_entries(result.tracks)
    scenario["ais"] = metadata_section(result)
    params["scenario"] = scenario
    s = result.settings
    header = [
        f"# Generated by `usv-formation ais-import` from {'; '.join(s['sources'])}.",
        f"# Window {s['window_start_utc']} .. {s['window_end_utc']} (scenario time 0 = window start).",
        f"# Origin lat {s['origin_lat']:.6f}, lon {s['origin_lon']:.6f}; {s['projection']}.",
        f"# {result.stats['ships']} ship(s), {result.stats['tracks']} track(s), {result.stats['samples']} samples, "
        f"{len(result.issues)} issue(s) in the input (see the command's output or --report).",
    ]
    if template is not None:
        header.append(f"# Everything but target_ships and ais comes from the template {template} "
                      "(its comments are not carried over).")
    else:
        header.append("# The leader start/goal and the formation are placeholders: set them before use.")
    if s["default_size"]:
        header.append(f"# Ships with size_from: default-size had no size in the AIS data; "
                      f"--default-size {s['default_size'][0]:g},{s['default_size'][1]:g} m was used.")
    body = yaml.dump({node: {"ros__parameters": params}}, Dumper=_ScenarioDumper, default_flow_style=False,
                     sort_keys=False, width=100)
    out.parent.mkdir(parents=True, exist_ok=True)
    # written next to the target and checked before it replaces anything: a file that does not load
    # (a bug here, not bad input) never takes the place of a good one
    tmp = out.with_name(out.stem + ".ais-import-tmp.yaml")
    tmp.write_text("\n".join(header) + "\n" + body, encoding="utf-8")
    try:
        load_scenario(tmp)
    except Exception:
        tmp.unlink()
        raise
    tmp.replace(out)
    return out


def report_dict(result: AisImport, out_path: str | Path | None = None) -> dict[str, Any]:
    """Everything about an import as JSON-ready data (for --report)."""
    ships = []
    for t in result.tracks:
        yaw0 = float(t.course_yaw[0])
        ships.append({
            "name": t.name, "mmsi": t.mmsi, "vessel_name": t.vessel_name, "length_m": t.length, "beam_m": t.beam,
            "size_from": t.size_from, "samples": len(t.times), "t_start_s": float(t.times[0]),
            "t_end_s": float(t.times[-1]), "start_xy_m": _round(t.xy[0]),
            "start_course_yaw_rad": None if math.isnan(yaw0) else round(yaw0, 6),
            "first_line": f"{t.source}:{t.first_line}",
        })
    settings = dict(result.settings)
    return {
        "output": str(out_path) if out_path else None,
        "settings": settings,
        "counts": dict(sorted(result.stats.items())),
        "ships": ships,
        "issues": [{"source": i.source, "line": i.line, "message": i.message} for i in result.issues],
    }


# --------------------------------------------------------------------------- command-line values


def parse_numbers(text: str, option: str, count: int, form: str) -> list[float]:
    """``"a,b,c"`` -> floats; a message naming the option, its value and the form allowed."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{option} {text!r}: must be {form} ({count} comma-separated numbers)")
    return values


def parse_mmsi_list(items: Sequence[str] | None) -> frozenset[int] | None:
    """``["372000000,352001234", "123456789"]`` -> MMSIs; None when no list was given."""
    if not items:
        return None
    out = set()
    for item in items:
        for part in item.split(","):
            part = part.strip()
            if not part:
                continue
            if not part.isdigit() or not _valid_mmsi(int(part)):
                raise ValueError(f"--mmsi {part!r}: an MMSI is an integer in 1..999999999")
            out.add(int(part))
    return frozenset(out)


def template_clock_note(template: str | Path, result: AisImport) -> str | None:
    """A note when a template's ``start_clock`` (its t = 0) differs from this import's window start
    and no --start was given."""
    from ..core.params import load_ros_params
    from ..core.scenario import scenario_path

    sc = load_ros_params(scenario_path(template)).get("scenario")
    clock = sc.get("start_clock") if isinstance(sc, Mapping) else None
    if clock is None or result.settings["start_given"]:
        return None  # an explicit --start is the user's choice of t = 0
    try:
        same = abs(parse_utc(str(clock)) - result.settings["window_start_unix"]) < 1e-6
    except ValueError:
        same = False
    if same:
        return None
    return (f"  note: the template's start_clock is {clock!r} (its t = 0; a time without a zone may be local), "
            f"this import's t = 0 is {result.settings['window_start_utc']}: pass --start with the template's t = 0 "
            "in UTC if the ships' times must agree with it")


def summary_lines(result: AisImport, out: str | Path, max_issues: int = 20,
                  template: str | Path | None = None) -> list[str]:
    """What the command prints: counts, ships, and the issues as ``file:line: message`` (capped)."""
    st, s = result.stats, result.settings
    lines = [
        f"wrote {out}: {st['ships']} ship(s) as {st['tracks']} track(s), {st['samples']} samples "
        f"({'every ' + format(s['resample_s'], 'g') + ' s' if s['resample_s'] > 0 else 'at the AIS fixes'}), "
        f"from {st['positions_used']} position(s)",
        f"  window {s['window_start_utc']} .. {s['window_end_utc']} = scenario time 0 .. {s['duration_s']:.0f} s; "
        f"origin lat {s['origin_lat']:.6f}, lon {s['origin_lon']:.6f}; farthest sample "
        f"{s['max_distance_from_origin_m'] / 1000:.2f} km from it",
    ]
    skipped = {k: v for k, v in sorted(st.items()) if k.startswith(("filtered_", "ignored_", "duplicate_"))
               or k.endswith("_not_available")}
    if skipped:
        lines.append("  not used (counted, not issues): " + ", ".join(f"{k} {v}" for k, v in skipped.items()))
    if s["max_distance_from_origin_m"] > 20_000:
        lines.append(f"  warning: samples reach {s['max_distance_from_origin_m'] / 1000:.0f} km from the origin; the "
                     "tangent-plane error grows as d^3/(6 R^2) (3 cm at 20 km, 25 cm at 40 km); narrow --bbox")
    note = template_clock_note(template, result) if template is not None else None
    if note:
        lines.append(note)
    for t in result.tracks:
        label = f"{t.vessel_name!r}, " if t.vessel_name else ""
        lines.append(f"  {t.name}: {label}{t.length:g} x {t.beam:g} m"
                     f"{' (--default-size)' if t.size_from != 'ais' else ''}, {len(t.times)} samples, "
                     f"t {t.times[0]:g} .. {t.times[-1]:g} s")
    lines.append(f"{len(result.issues)} issue(s) in the input" + (":" if result.issues else ""))
    for i in result.issues[:max_issues]:
        lines.append(f"  {i}")
    if len(result.issues) > max_issues:
        lines.append(f"  ... and {len(result.issues) - max_issues} more (all of them in --report FILE.json)")
    return lines
