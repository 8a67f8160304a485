"""Export a session and its report to the formats labs keep: NeXus/HDF5, NetCDF (xarray), CSV.

    from gonio.export import open_dataset, write_nexus, write_netcdf, write_csv
    ds = open_dataset("sessions/my-sample")               # the curve as an xarray.Dataset
    ds = open_dataset("sessions/my-sample", frames=True)  # ... plus the image stack
    write_nexus("sessions/my-sample", "my-sample.nxs")

The per-angle radiance, its standard error and the fits come from the session's `report.json`
(`docs/report-schema.md`, written by `gonio analyze`); the frames and the resolved config from the
session itself (`acquisition.reader`, checksums verified). Angles are in degrees.
"""

from __future__ import annotations

from gonio.export.dataset import ExportInput, load_input, open_dataset
from gonio.export.nexus import write_nexus
from gonio.export.tabular import write_csv, write_netcdf

__all__ = ["ExportInput", "load_input", "open_dataset", "write_csv", "write_netcdf", "write_nexus"]
