"""Measurement tables from other instruments: CSV files and the CUReT BRDF database, read into
one plain data object (`Table`: per-measurement theta_i, theta_r, phi_r in degrees, value,
stderr or None, excluded rows with reasons, source metadata)."""

from analysis.tables.csv_table import lab_to_model_azimuth, read_csv_table
from analysis.tables.curet import parse_samples, read_curet
from analysis.tables.curet_names import CURET_NAMES
from analysis.tables.data import Excluded, Table

__all__ = [
    "CURET_NAMES",
    "Excluded",
    "Table",
    "lab_to_model_azimuth",
    "parse_samples",
    "read_csv_table",
    "read_curet",
]
