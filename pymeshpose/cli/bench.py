"""``pymeshpose bench``: runs the benchmark scripts of a source checkout's bench/ folder.

    pymeshpose bench                 # every bench/*.py (not _*.py), in name order
    pymeshpose bench fps kernels     # bench/fps.py, then bench/kernels.py
    pymeshpose bench --list

Each script runs as ``python bench/<name>.py [ARGS after --]`` in its own process; the command
only finds and runs them (the benchmarks live in the repository, not in the installed package).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pymeshpose bench",
                                description="Run the benchmark scripts under bench/ (of a pymeshpose source checkout).",
                                epilog="Arguments after -- are passed to every script.")
    p.add_argument("names", nargs="*", metavar="NAME", help="scripts to run, e.g. fps (default: all)")
    p.add_argument("--bench-dir", metavar="DIR",
                   help="the bench folder (default: ./bench, else the one beside the installed package's source)")
    p.add_argument("--list", action="store_true", help="list the available scripts and exit")
    return p


def _fail(message: str) -> int:
    print(f"pymeshpose bench: error: {message}", file=sys.stderr)
    return 2


def find_bench_dir(given: str | None = None) -> Path | None:
    """The bench folder: ``given``, else ./bench, else <source root>/bench; None when there is none."""
    if given is not None:
        return Path(given) if Path(given).is_dir() else None
    import pymeshpose

    for candidate in (Path.cwd() / "bench", Path(pymeshpose.__file__).resolve().parents[1] / "bench"):
        if candidate.is_dir():
            return candidate
    return None


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    folder = find_bench_dir(args.bench_dir)
    if folder is None:
        where = args.bench_dir or "./bench (or beside the package source)"
        return _fail(f"no bench folder at {where}; the benchmarks ship with the source repository")
    available = sorted(p.stem for p in folder.glob("*.py") if not p.name.startswith("_"))
    if args.list:
        print("\n".join(available) if available else f"(no scripts in {folder})")
        return 0
    names = args.names or available
    missing = [n for n in names if n not in available]
    if missing:
        return _fail(f"{', '.join(str(folder / (n + '.py')) for n in missing)} not found (available: "
                     f"{', '.join(available) or 'none'})")
    if not names:
        return _fail(f"no benchmark scripts in {folder}")
    status = 0
    for name in names:
        print(f"== bench/{name}.py", flush=True)
        rc = subprocess.call([sys.executable, str(folder / f"{name}.py"), *extra], cwd=folder.parent)
        if rc != 0:
            print(f"pymeshpose bench: bench/{name}.py exited with {rc}", file=sys.stderr)
            status = rc
    return status


if __name__ == "__main__":
    raise SystemExit(main())
