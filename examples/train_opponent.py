"""``python examples/train_opponent.py ARGS`` is ``python -m sb3_coolman.train_opponent ARGS`` (see its ``--help``)."""

import sys

from sb3_coolman.train_opponent import cli

if __name__ == "__main__":
    sys.exit(cli())
