"""analysis/aot.py, the ahead-of-time build of the compiled modules, on a toy module (one 3-line
function: a build costs seconds): the lock (two processes, one builds, the other loads its module),
the failure marker (written by a failed build; the next process neither builds nor imports numba,
and warns once), an unwritable folder (no numba import, the fallback) and a stale source (a new
name, a rebuild)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from analysis import aot

ROOT = Path(__file__).resolve().parents[2]
SIGNATURE = "f8(f8, f8)"
TOY = "K = {k}\n\n\ndef add(a, b):\n    return a + b + K\n"

# the toy target, as a subprocess builds it: argv = source file, then what to do
HELPER = """
import sys, time, warnings
from pathlib import Path
from analysis import aot

src = Path(sys.argv[1])

def configure(cc):
    ns = {"__name__": "toy"}
    exec(src.read_text(), ns)
    if "fail" in ns:
        raise RuntimeError("link failed: no Python headers")
    cc.export("add", "f8(f8, f8)")(ns["add"])

def make():
    return aot.Target("toy", aot.module_path("toy_aot_", [src], ["f8(f8, f8)"]), configure)

if sys.argv[2] == "race":
    Path(sys.argv[3]).touch()
    while not Path(sys.argv[4]).exists():
        time.sleep(0.01)
    t = make()
    built = aot.build(t.path, t.configure)
    print(built, aot.load(t.path).add(1.0, 2.0))
else:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = [aot.obtain(make, "toy: ahead-of-time module", "the Python path") for _ in range(2)]
    print(got == [None, None], "numba" in sys.modules, len(caught))
    for w in caught:
        print(w.message)
"""


def _env(cache: Path) -> dict[str, str]:
    return {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT)}


def _helper(tmp_path: Path, cache: Path, *args: str) -> subprocess.Popen[str]:
    script = tmp_path / "helper.py"
    script.write_text(HELPER)
    return subprocess.Popen([sys.executable, str(script), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT, env=_env(cache))


def _out(proc: subprocess.Popen[str]) -> list[str]:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    return out.splitlines()


def _toy(tmp_path: Path, k: int = 1, fail: bool = False) -> Path:
    src = tmp_path / "toy_src.py"
    src.write_text(TOY.format(k=k) + ("fail = True\n" if fail else ""))
    return src


def _target(src: Path) -> aot.Target:
    def configure(cc: object) -> None:
        ns: dict[str, object] = {"__name__": "toy"}
        exec(src.read_text(), ns)
        cc.export("add", SIGNATURE)(ns["add"])  # type: ignore[attr-defined]

    return aot.Target("toy", aot.module_path("toy_aot_", [src], [SIGNATURE]), configure)


def test_two_processes_building_one_module_build_it_once(tmp_path: Path) -> None:
    """Both processes find no module and call build at the same moment: the lock makes one build
    and the other wait, then load the first one's module (without it both would build)."""
    src, cache = _toy(tmp_path), tmp_path / "cache"
    go = tmp_path / "go"
    procs = [_helper(tmp_path, cache, str(src), "race", str(tmp_path / f"ready{i}"), str(go))
             for i in range(2)]
    deadline = time.monotonic() + 120
    while not all((tmp_path / f"ready{i}").exists() for i in range(2)):
        assert time.monotonic() < deadline, "helpers did not start"
        time.sleep(0.02)
    go.touch()
    outs = sorted(_out(p)[0] for p in procs)
    assert outs == ["False 4.0", "True 4.0"]
    assert len(list(cache.glob("toy_aot_*.so"))) == 1
    assert not list(cache.glob(".build-*"))  # the temporary folders are gone


def test_a_failed_build_leaves_a_marker_and_is_not_retried(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """A build that fails (here at its configure step, after numba is imported) writes
    <module>.failed with its reason; a later process neither builds nor imports numba, warns once
    for two calls naming the marker, and deleting the marker retries."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    src = _toy(tmp_path, fail=True)
    failing = aot.Target("toy", aot.module_path("toy_aot_", [src], [SIGNATURE]),
                         lambda cc: (_ for _ in ()).throw(RuntimeError("link failed: no Python headers")))
    with pytest.raises(RuntimeError, match="link failed"):
        aot.build(failing.path, failing.configure)
    marker = failing.path.with_name(failing.path.name + ".failed")
    assert marker.read_text().strip() == "RuntimeError: link failed: no Python headers"
    assert not failing.path.exists()

    lines = _out(_helper(tmp_path, cache, str(src), "obtain"))
    assert lines[0] == "True False 1"  # None twice, numba not imported, one warning
    assert "an earlier build failed: RuntimeError: link failed" in lines[1]
    assert f"delete {marker} to retry" in lines[1] and "using the Python path" in lines[1]

    marker.unlink()
    good = _target(src)
    assert good.path == failing.path
    assert aot.build(good.path, good.configure) is True
    assert aot.load(good.path).add(1.0, 2.0) == 4.0


def test_an_unwritable_cache_folder_falls_back_without_importing_numba(tmp_path: Path) -> None:
    """The cache folder cannot be made (its parent is a file; a read-only folder fails the same
    check): the fallback, one warning, numba never imported, no marker anywhere."""
    (tmp_path / "afile").write_text("")
    cache = tmp_path / "afile" / "cache"
    lines = _out(_helper(tmp_path, cache, str(_toy(tmp_path)), "obtain"))
    assert lines[0] == "True False 1"
    assert "toy: ahead-of-time module unavailable" in lines[1] and "using the Python path" in lines[1]
    assert not list(tmp_path.rglob("*.failed"))


def test_a_changed_source_gets_a_new_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The module's name hashes its sources: an edit names a new file, which is built (the stale
    one is never loaded for the new source)."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    src = _toy(tmp_path, k=1)
    old = _target(src)
    assert aot.build(old.path, old.configure) is True
    assert aot.build(old.path, old.configure) is False  # cached
    assert aot.load(old.path).add(1.0, 2.0) == 4.0
    _toy(tmp_path, k=2)
    new = _target(src)
    assert new.path != old.path and not new.path.exists()
    assert aot.build(new.path, new.configure) is True
    assert aot.load(new.path).add(1.0, 2.0) == 5.0


def test_the_install_step_never_fails_the_install(tmp_path: Path) -> None:
    """`python -m analysis.prebuild` where nothing can be built (the cache folder's parent is a file):
    one "failed" line per module with its reason, and exit status 0 (the fallbacks work)."""
    from analysis.prebuild import targets

    (tmp_path / "afile").write_text("")
    out = subprocess.run([sys.executable, "-m", "analysis.prebuild"], capture_output=True, text=True,
                         cwd=ROOT, env=_env(tmp_path / "afile" / "cache"), timeout=300)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("  ")]
    assert len(lines) == len(targets()) == 5
    assert all(" failed " in ln and "NotADirectoryError" in ln for ln in lines)
    assert "(5 failed: those use numba's JIT or the Python path)" in out.stdout


def test_stale_modules_are_those_of_the_current_families_only(tmp_path: Path) -> None:
    """stale_files: another hash of a current module's family (and its lock and failure files) is
    stale; the current modules, other families, other suffixes and names that only look alike are not;
    prune counts them without --prune and deletes exactly them with it."""
    from analysis import prebuild

    ext = aot.importlib.machinery.EXTENSION_SUFFIXES[0]
    current = [tmp_path / f"fit_lm2_aot_{'a' * 16}{ext}", tmp_path / f"fit_lm2_aot_{'b' * 16}{ext}",
               tmp_path / f"map_kernels_aot_fit_{'c' * 16}{ext}"]
    stale = [tmp_path / f"fit_lm2_aot_{'0123456789abcdef'}{ext}",
             tmp_path / f"fit_lm2_aot_{'0123456789abcdef'}{ext}.lock",
             tmp_path / f"map_kernels_aot_fit_{'d' * 16}{ext}.failed"]
    kept = [*current, current[0].with_name(current[0].name + ".lock"),
            tmp_path / f"map_kernels_aot_scan_{'e' * 16}{ext}",  # another family (no current target)
            tmp_path / f"fit_lm2_aot_{'0123456789abcdeZ'}{ext}",  # not a hex hash
            tmp_path / f"fit_lm2_aot_{'f' * 15}{ext}",  # too short a hash
            tmp_path / f"fit_lm2_aot_{'f' * 16}.so.bak", tmp_path / "fit_lm2_aot_x.py"]
    for f in stale + kept:
        f.write_bytes(b"x" * 1000)
    assert aot.stale_files(current) == sorted(stale)
    targets = [aot.Target(p.name, p, lambda cc: None) for p in current]
    line = prebuild.prune(targets, delete=False)
    assert f"1 stale compiled module of older sources (3 files, 0.0 MB) in {tmp_path}" in line
    assert line.endswith("`python -m analysis.prebuild --prune` deletes them")
    assert all(f.exists() for f in stale + kept)
    assert prebuild.prune(targets, delete=True).startswith("goniorig: deleted 1 stale compiled module")
    assert not any(f.exists() for f in stale) and all(f.exists() for f in kept)
    assert prebuild.prune(targets, delete=True) == ""
    assert aot.stale_files([tmp_path / "absent" / current[0].name]) == []


def test_the_install_step_rejects_an_unknown_argument(capsys: pytest.CaptureFixture[str]) -> None:
    from analysis import prebuild

    assert prebuild.main(["--purge"]) == 2
    assert "unknown argument '--purge'" in capsys.readouterr().err
