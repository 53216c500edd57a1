"""``python -m csglab`` and the ``csglab`` command run the command line (`csglab.cli.main`). A Ctrl-C while
torch is still being imported ends, like one during the run, with one line and exit status 130."""

import os
import sys


def _interrupted() -> None:
    """Exit with status 130 now. (Python exits by SIGINT instead, status −2, when a Ctrl-C once passed
    through C code that ran Python, as some extensions' imports do, even though it was caught.)"""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(130)


def run() -> int:
    from csglab.cliargs import program_name

    try:
        from csglab.cli import main
    except KeyboardInterrupt:
        print(f"{program_name(sys.argv[1:])}: interrupted", file=sys.stderr)
        _interrupted()
    code = main()
    if code == 130:
        _interrupted()
    return code


if __name__ == "__main__":
    raise SystemExit(run())
