"""gonio export: NeXus/HDF5, NetCDF and CSV round trips against the session and its report."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np


def _report(session: Path) -> dict:
    return json.loads((session / "analysis" / "report.json").read_text())


def _frames(session: Path) -> tuple[list, np.ndarray]:
    """The session's verified frames and their pixels decoded independently of gonio.export."""
    import cv2

    from acquisition.reader import read_session

    data = read_session(session)
    stack = np.stack([cv2.imread(str(f.path), cv2.IMREAD_UNCHANGED) for f in data.frames])
    return data, stack


def _column(report: dict, key: str) -> np.ndarray:
    return np.asarray([m[key] for m in report["measurements"]])


def test_nexus_round_trip(analysed_session, tmp_path):
    import h5py

    from gonio.export import write_nexus

    out = write_nexus(analysed_session, tmp_path / "s.nxs")
    report = _report(analysed_session)
    data, stack = _frames(analysed_session)
    with h5py.File(out, "r") as f:
        entry = f["entry"]
        assert entry.attrs["NX_class"] == "NXentry" and f.attrs["default"] == "entry"
        assert entry["instrument"].attrs["NX_class"] == "NXinstrument"
        assert entry["instrument/stage"].attrs["NX_class"] == "NXpositioner"
        assert entry["instrument/camera"].attrs["NX_class"] == "NXdetector"
        assert "geometry" in entry["instrument"]
        assert entry["sample"].attrs["NX_class"] == "NXsample"
        nxdata = entry["data"]
        assert nxdata.attrs["NX_class"] == "NXdata" and nxdata.attrs["signal"] == "radiance"
        assert list(nxdata.attrs["axes"]) == ["angle"]
        np.testing.assert_array_equal(nxdata["radiance"][()], _column(report, "radiance"))
        np.testing.assert_array_equal(nxdata["radiance_errors"][()], _column(report, "radiance_stderr"))
        np.testing.assert_array_equal(nxdata["angle"][()], _column(report, "angle_deg"))
        assert nxdata["angle"].attrs["units"] == "deg"
        np.testing.assert_array_equal(nxdata["measured_angle"][()], _column(report, "measured_deg"))
        np.testing.assert_array_equal(nxdata["valid"][()], _column(report, "valid"))
        cam = entry["instrument/camera"]
        np.testing.assert_array_equal(cam["data"][()], stack)
        np.testing.assert_array_equal(entry["frames/data"][()], stack)
        np.testing.assert_array_equal(cam["count_time"][()], [f.exposure_s for f in data.frames])
        np.testing.assert_array_equal(cam["frame_angle"][()], [f.measured_deg for f in data.frames])
        assert json.loads(entry["config/data"][()].decode()) == data.config
        assert json.loads(entry["analysis/report/data"][()].decode()) == report
        fits = entry["analysis/fits"]
        assert set(fits) == set(report["fits"])
        slope = report["fits"]["corrected-bk"]["params"]["slope"]
        assert fits["corrected-bk/slope"][()] == slope["value"]
        assert fits["corrected-bk/slope"].attrs["stderr"] == slope["stderr"]
        np.testing.assert_array_equal(fits["corrected-bk/slope"].attrs["ci95"], slope["ci95"])
        np.testing.assert_array_equal(
            fits["corrected-bk/predicted"][()], report["fits"]["corrected-bk"]["predicted"]
        )

        def no_nan(name, obj):
            if isinstance(obj, h5py.Dataset) and obj.dtype.kind == "f":
                assert np.all(np.isfinite(obj[()])), name

        f.visititems(no_nan)


def test_netcdf_round_trip(analysed_session, tmp_path):
    import xarray as xr

    from gonio.export import write_netcdf

    out = write_netcdf(analysed_session, tmp_path / "s.nc")
    report = _report(analysed_session)
    data, stack = _frames(analysed_session)
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert ds["radiance"].dims == ("angle",)
        np.testing.assert_array_equal(ds["angle"].values, _column(report, "angle_deg"))
        assert ds["angle"].attrs["units"] == "deg"
        for key in ("radiance", "radiance_stderr", "normalized", "stderr", "measured_deg", "pixels"):
            np.testing.assert_array_equal(ds[key].values, _column(report, key))
        np.testing.assert_array_equal(ds["valid"].values, _column(report, "valid"))
        assert list(ds["reason"].values) == list(_column(report, "reason"))
        np.testing.assert_array_equal(ds["frame_pixels"].values, stack)
        np.testing.assert_array_equal(ds["frame_measured_deg"].values, [f.measured_deg for f in data.frames])
        assert json.loads(ds.attrs["config"]) == data.config
        assert json.loads(ds.attrs["fits"]) == report["fits"]
        assert float(ds["radiance"].sel(angle=30.0)) == report["measurements"][6]["radiance"]


def test_csv_round_trip(analysed_session, tmp_path):
    from gonio.export import write_csv

    out = write_csv(analysed_session, tmp_path / "s.csv")
    report = _report(analysed_session)
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(report["measurements"])
    for row, m in zip(rows, report["measurements"], strict=True):
        for key in ("angle_deg", "measured_deg", "radiance", "radiance_stderr", "normalized", "stderr"):
            assert float(row[key]) == m[key], key
        assert int(row["pixels"]) == m["pixels"]
        assert row["valid"] == ("true" if m["valid"] else "false") and row["reason"] == m["reason"]


def test_open_dataset_from_a_session_a_report_folder_and_a_report_file(analysed_session):
    from gonio.export import open_dataset

    report = _report(analysed_session)
    for source in (
        analysed_session,
        analysed_session / "analysis",
        analysed_session / "analysis" / "report.json",
    ):
        ds = open_dataset(source)
        np.testing.assert_array_equal(ds["radiance"].values, _column(report, "radiance"))
        assert ds.attrs["session_id"] == report["session"]["id"]
    with_frames = open_dataset(analysed_session / "analysis" / "report.json", frames=True)
    assert with_frames["frame_pixels"].shape == (19, 240, 320)


def test_cli_writes_the_default_file_and_never_overwrites(analysed_session, tmp_path, capsys):
    from gonio.cli import main

    session = tmp_path / "copy"
    shutil.copytree(analysed_session, session)
    assert main(["export", str(session), "--to", "csv"]) == 0
    out = session / "analysis" / "export.csv"
    assert str(out) in capsys.readouterr().out
    before = out.read_bytes()
    assert main(["export", str(session), "--to", "csv"]) == 2
    assert "exists; not overwritten" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert (
        main(["export", str(session), "--to", "nexus", "--no-frames", "--out", str(tmp_path / "a.nxs")]) == 0
    )
    import h5py

    with h5py.File(tmp_path / "a.nxs") as f:
        assert "data" not in f["entry/instrument/camera"] and "radiance" in f["entry/data"]


def test_a_session_without_report_is_a_clear_error(analysed_session, tmp_path, capsys):
    from gonio.cli import main

    session = tmp_path / "bare"
    shutil.copytree(analysed_session, session, ignore=shutil.ignore_patterns("analysis"))
    assert main(["export", str(session), "--to", "netcdf"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "gonio analyze" in err and "report.json" in err


def test_a_report_with_a_null_radiance_names_the_key(analysed_session, tmp_path, capsys):
    from gonio.cli import main

    report = _report(analysed_session)
    report["measurements"][3]["radiance"] = None
    path = tmp_path / "report.json"
    path.write_text(json.dumps(report))
    assert main(["export", str(path), "--to", "csv", "--out", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "measurements[3].radiance" in err and not (tmp_path / "x.csv").exists()


def test_not_a_report_is_refused(tmp_path, capsys):
    from gonio.cli import main

    path = tmp_path / "report.json"
    path.write_text('{"hello": 1}')
    assert main(["export", str(path), "--to", "csv", "--out", str(tmp_path / "x.csv")]) == 2
    assert "not a goniorig report" in capsys.readouterr().err
