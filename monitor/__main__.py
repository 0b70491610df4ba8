"""``python -m safeacc.monitor [FLAGS]``: ``safeacc monitor [FLAGS]`` without loading the
other commands.

The ``safeacc`` entry point imports every command to build its parser (the falsifier's
scipy among them: seconds on a loaded machine); a monitor that is restarted in a car
should not wait for them.  Same flags, same exit status (2 and one line on stderr for a
bad configuration, a missing file or a bad log).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from safeacc.cli import monitor as command
from safeacc.core.config import ConfigError


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m safeacc.monitor")
    sub = parser.add_subparsers(dest="command", required=True)
    command.add_subcommand(sub)
    args = parser.parse_args(["monitor", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.handler(args))
    except (ConfigError, FileNotFoundError) as exc:
        print(f"safeacc monitor: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
