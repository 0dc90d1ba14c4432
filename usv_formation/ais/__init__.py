"""AIS import: AIS data (MarineCadastre CSV or raw NMEA) -> target-ship tracks in a scenario's
ENU frame (``usv-formation ais-import``). The code is :mod:`.importer`; its public names are
here. Imports neither rclpy nor torch."""

from .importer import (  # noqa: F401
    COG_NOT_AVAILABLE, CSV_OPTIONAL, CSV_REQUIRED, HEADING_NOT_AVAILABLE, KNOT, LAT_NOT_AVAILABLE,
    LON_NOT_AVAILABLE, MAX_AIS_BEAM, MAX_AIS_LENGTH, POSITION_TYPES, PROJECTION, SOG_NOT_AVAILABLE,
    STATIC_TYPES, WGS84_A, WGS84_E2, WGS84_F, AisFilter, AisImport, AisIssue, AisPosition, AisRead,
    AisStatic, AisTrack, check_bbox, course_to_yaw, default_origin, detect_format, format_utc,
    import_ais, metadata_section, minimal_scenario, parse_mmsi_list, parse_numbers, parse_utc,
    project_enu, read_ais, read_ais_csv, read_ais_nmea, report_dict, resolve_origin, ship_entries,
    summary_lines, template_clock_note, template_geo_origin, write_scenario)

__all__ = [
    "COG_NOT_AVAILABLE", "CSV_OPTIONAL", "CSV_REQUIRED", "HEADING_NOT_AVAILABLE", "KNOT", "LAT_NOT_AVAILABLE",
    "LON_NOT_AVAILABLE", "MAX_AIS_BEAM", "MAX_AIS_LENGTH", "POSITION_TYPES", "PROJECTION", "SOG_NOT_AVAILABLE",
    "STATIC_TYPES", "WGS84_A", "WGS84_E2", "WGS84_F", "AisFilter", "AisImport", "AisIssue", "AisPosition", "AisRead",
    "AisStatic", "AisTrack", "check_bbox", "course_to_yaw", "default_origin", "detect_format", "format_utc",
    "import_ais", "metadata_section", "minimal_scenario", "parse_mmsi_list", "parse_numbers", "parse_utc",
    "project_enu", "read_ais", "read_ais_csv", "read_ais_nmea", "report_dict", "resolve_origin", "ship_entries",
    "summary_lines", "template_clock_note", "template_geo_origin", "write_scenario",
]
