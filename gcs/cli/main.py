"""`gcs`: the command line. One module per command, each with its own main()."""

from __future__ import annotations

import sys

COMMANDS = {
    "fly": ("gcs.cli.fly", "fly a real vehicle in a mocap arena"),
    "sitl": ("gcs.cli.sitl", "fly N throws against the built-in simulator"),
    "campaign": ("gcs.cli.campaign", "lockstep sitl over every named profile in configs/, one table"),
    "sweep": ("gcs.cli.sweep", "grid or random search over design parameters, tuning and reporting seeds apart"),
    "plot": ("gcs.cli.plot", "plot a flight log: planned vs flown path and the ball"),
    "export": ("gcs.cli.export", "a flight log as an MCAP recording, for Foxglove"),
    "bench": ("gcs.cli.bench", "planner and estimator benchmarks"),
    "config": ("gcs.cli.config_cmd", "check a config file, or print the defaults / the reference"),
    "faults": ("gcs.cli.fault_campaign", "sum fault-campaign summaries (gcs sitl --faults) into one table"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: gcs COMMAND [options]\n\ncommands:")
        for name, (_, doc) in COMMANDS.items():
            print(f"  {name:8s} {doc}")
        print("\n'gcs COMMAND --help' for a command's options")
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"gcs: unknown command {name!r} (one of: {', '.join(COMMANDS)})", file=sys.stderr)
        return 2
    import importlib
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
