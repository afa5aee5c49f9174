"""``pymeshpose`` entry point: dispatches ``pymeshpose <command> ...`` to ``pymeshpose.cli.<command>.main``."""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "demo": "build a small object, synthesise data, train, evaluate and write a report",
    "synth": "synthesise a BOP-format training dataset",
    "train": "train a pose network on a BOP dataset",
    "eval": "evaluate a checkpoint on a BOP dataset split",
    "score": "BOP19 scores (AR of VSD, MSSD, MSPD) of any method's results CSV",
    "predict": "estimate poses in one image",
    "track": "track poses through a video or a folder of frames",
    "export": "write the compact release file of a trained network",
    "bench": "run the benchmarks",
}


def _usage() -> str:
    lines = ["usage: pymeshpose <command> [options]", "", "commands:"]
    lines += [f"  {name:<8} {help_}" for name, help_ in COMMANDS.items()]
    lines += ["", "Run 'pymeshpose <command> --help' for a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"pymeshpose: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(f"pymeshpose.cli.{name}")
    except ModuleNotFoundError as e:
        if e.name != f"pymeshpose.cli.{name}":
            raise
        print(f"pymeshpose: command {name!r} is not available in this version", file=sys.stderr)
        return 2
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
