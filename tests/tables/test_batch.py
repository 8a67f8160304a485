"""Batch fits through dask: local processes and a real dask.distributed cluster (scheduler and
workers on loopback) give the same fits; summary.json and index.html link every report."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_fit_cli import synthetic_csv  # noqa: E402

from analysis.tables import read_csv_table  # noqa: E402
from gonio.batch import fit_tables  # noqa: E402
from gonio.cli import main  # noqa: E402

MODELS = ["lambert", "lambert+vh-rough"]


def _tables(tmp_path: Path) -> list:
    out = []
    for k, (d, m) in enumerate(((0.5, 0.25), (0.8, 0.4), (0.3, 0.2))):
        p = synthetic_csv(tmp_path / f"t{k}.csv", seed=k, diffuse_fraction=d, slope=m)
        out.append(read_csv_table(p))
    return out


def _fits(rows: list) -> list:
    return [{m: {k: v for k, v in f.items() if k != "seconds"} for m, f in r["fits"].items()} for r in rows]


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as c:
        yield c


def test_local_and_distributed_give_the_same_fits(tmp_path, cluster):
    tables = _tables(tmp_path)
    local = fit_tables(tables, tmp_path / "local", MODELS, workers=2)
    dist = fit_tables(tables, tmp_path / "dist", MODELS, scheduler=cluster.scheduler_address)
    assert _fits(local) == _fits(dist)
    assert [r["best_model"] for r in local] == ["lambert+vh-rough"] * 3
    summary = json.loads((tmp_path / "dist" / "summary.json").read_text())
    assert summary["scheduler"] == cluster.scheduler_address
    assert [s["name"] for s in summary["samples"]] == ["t0", "t1", "t2"]
    for s in summary["samples"]:
        assert {"sample", "name", "best_model", "fits"} <= set(s)
        assert (tmp_path / "dist" / s["report"]).exists()
        assert (tmp_path / "dist" / s["report"]).with_name("report.json").exists()
    index = (tmp_path / "dist" / "index.html").read_text()
    assert all(f"href='{s['report']}'" in index for s in summary["samples"])


def test_unreachable_scheduler_is_bad_input(tmp_path, capsys):
    p = synthetic_csv(tmp_path / "t.csv")
    code = main(
        [
            "fit",
            str(p),
            "--models",
            "lambert",
            "--scheduler",
            "tcp://127.0.0.1:1",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert code == 2
    assert "--scheduler tcp://127.0.0.1:1: cannot connect" in capsys.readouterr().err


def test_curet_samples_in_parallel(curet_dir, tmp_path, capsys):
    out = tmp_path / "curet"
    code = main(
        [
            "fit",
            str(curet_dir / "abrdf.dat"),
            "--sample",
            "6,12",
            "--models",
            "lambert,oren-nayar",
            "--out",
            str(out),
            "--workers",
            "2",
        ]
    )
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert [(s["sample"], s["name"]) for s in summary["samples"]] == [(6, "Sandpaper"), (12, "Rough paper")]
    assert (out / "sample-06" / "report.html").exists() and (out / "sample-12" / "report.json").exists()


def test_analyze_several_sessions(tmp_path, capture_scene_for_batch, cluster):
    a = capture_scene_for_batch("sim-sandpaper.toml", tmp_path / "a", [])
    b = capture_scene_for_batch("sim-very-rough.toml", tmp_path / "b", [])
    out = tmp_path / "batch"
    assert (
        main(
            [
                "analyze",
                str(a),
                str(b),
                "--models",
                "vh-rough,lambert",
                "--out",
                str(out),
                "--scheduler",
                cluster.scheduler_address,
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert [Path(s["name"]).name for s in summary["samples"]] == ["a", "b"]
    assert all(s["best_model"] == "vh-rough" for s in summary["samples"])
    assert (out / "a" / "report.html").exists() and (out / "b" / "report.json").exists()
