"""
``sb3-coolman COMMAND ARGS`` (or ``python -m sb3_coolman COMMAND ARGS``): the package's commands, each also
``python -m sb3_coolman.COMMAND ARGS``.
"""

import importlib
import sys
from typing import Optional

#: The commands, by name, and the module that runs each.
COMMANDS = {
    "train": "sb3_coolman.train",
    "evaluate": "sb3_coolman.evaluate",
    "enjoy": "sb3_coolman.enjoy",
    "scale": "sb3_coolman.scale",
    "tune": "sb3_coolman.tune",
    "train_opponent": "sb3_coolman.train_opponent",
    "campaign": "sb3_coolman.campaign",
    "plot": "sb3_coolman.plot_curves",
    "quickstart": "sb3_coolman.quickstart",
}


def main(argv: Optional[list[str]] = None) -> int:
    """
    :param argv: the command's name and its arguments (default: ``sys.argv[1:]``).
    :return: the command's exit status.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: sb3-coolman COMMAND [ARGS]  (sb3-coolman COMMAND --help for a command's options)\n\ncommands: "
              + ", ".join(COMMANDS))
        return 0 if argv else 2
    if argv[0] not in COMMANDS:
        print(f"sb3-coolman: error: unknown command {argv[0]!r}; choose one of: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    return importlib.import_module(COMMANDS[argv[0]]).cli(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
