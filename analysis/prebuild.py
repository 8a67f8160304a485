"""``python -m analysis.prebuild``: build every compiled module of goniorig ahead of time (the
Makefile runs it after ``pip install``): the B-K series kernel, each registry compiled form's
solver, the map's kernels (analysis/aot.py builds each one), two at a time in separate processes,
one line each (built / cached / failed, wall and CPU seconds, the reason). It never fails the
install: exit status 0 whatever happens to a build, as the fallbacks (numba's JIT, the Python
path) give the same results within rounding. It counts the modules of older sources left in the
cache folder (`analysis.aot.stale_files`); ``--prune`` deletes them. Its own module, so that
analysis/aot.py imports none of the modules it builds for (no import cycle)."""

from __future__ import annotations

import os
import sys
import time

from analysis.aot import Target, build, cache_dir, load, stale_files


def targets() -> list[Target]:
    """Every compiled module of goniorig: the series kernel, each registry compiled form's solver,
    the map's kernels."""
    from analysis.fitting.problem import compiled_targets
    from analysis.maps import kernels_compiled
    from analysis.models import bk_series_compiled

    return [bk_series_compiled.target(), *compiled_targets(), *kernels_compiled.targets()]


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _install(index: int) -> tuple[str, str, float, float, str]:
    """Build targets()[index] in this (worker) process: (name, status, wall s, CPU s, reason)."""
    t0, c0 = time.perf_counter(), _cpu()
    target = targets()[index]
    try:
        status = "built" if build(target.path, target.configure, target.around) else "cached"
        load(target.path)
        reason = ""
    except Exception as exc:
        status, reason = "failed", f"{type(exc).__name__}: {exc}"
    return target.name, status, time.perf_counter() - t0, _cpu() - c0, reason


def prune(current: list[Target], delete: bool) -> str:
    """One line on the stale modules beside `current` (analysis.aot.stale_files): deleted if
    `delete`, else counted with the command that deletes them; '' where there are none."""
    files = stale_files([t.path for t in current])
    if not files:
        return ""
    size = 0
    for f in files:
        try:
            size += f.stat().st_size
            if delete:
                f.unlink()
        except FileNotFoundError:  # another process pruned it meanwhile
            pass
    mods = sum(not f.name.endswith((".lock", ".failed")) for f in files)
    what = f"{mods} stale compiled module{'' if mods == 1 else 's'} of older sources"
    what += f" ({len(files)} files, {size / 2**20:.1f} MB) in {files[0].parent}"
    if delete:
        return f"goniorig: deleted {what}"
    return f"goniorig: {what}: `python -m analysis.prebuild --prune` deletes them"


def main(argv: list[str] | None = None) -> int:
    """Build every compiled module, two at a time in separate processes; one line each; exit status 0
    even where builds, the worker processes or the pool itself fail (the fallbacks work). ``--prune``
    also deletes the stale modules of older sources (`prune`)."""
    import multiprocessing

    args = sys.argv[1:] if argv is None else argv
    unknown = [a for a in args if a != "--prune"]
    if unknown:
        print(f"python -m analysis.prebuild: unknown argument {unknown[0]!r} (only --prune)", file=sys.stderr)
        return 2
    from concurrent.futures import ProcessPoolExecutor, as_completed

    t0, c0 = time.perf_counter(), _cpu()
    everything = targets()
    print(f"goniorig: building {len(everything)} compiled modules ahead of time into {cache_dir()} "
          "(once per installation: minutes of CPU where none is built yet)", flush=True)
    failed = 0
    todo = []
    for i, target in enumerate(everything):
        if target.path.exists():
            print(f"  {target.name:<36} cached", flush=True)
        else:
            todo.append(i)
    try:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=2, mp_context=ctx, max_tasks_per_child=1) as pool:
            futures = {pool.submit(_install, i): everything[i].name for i in todo}
            for fut in as_completed(futures):
                try:
                    name, status, wall, cpu, reason = fut.result()
                except Exception as exc:  # a worker killed (out of memory), a crash in the compiler
                    name, status, wall, cpu, reason = futures[fut], "failed", 0.0, 0.0, repr(exc)
                failed += status == "failed"
                tail = f": {reason}" if reason else ""
                print(f"  {name:<36} {status:<7} {wall:6.1f} s wall {cpu:6.1f} s CPU{tail}", flush=True)
    except Exception as exc:  # no process pool at all: the modules are built on first use instead
        print(f"goniorig: compiled modules not built ahead of time ({exc!r}): each is built on first use",
              flush=True)
    print(f"goniorig: compiled modules ready in {time.perf_counter() - t0:.1f} s wall, "
          f"{_cpu() - c0:.1f} s CPU ({failed} failed: those use numba's JIT or the Python path)",
          flush=True)
    line = prune(everything, "--prune" in args)
    if line:
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
